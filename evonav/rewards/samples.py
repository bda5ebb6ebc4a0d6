"""Synthetic states and episodes for smoke tests, unit tests and the benchmark.

They follow the interface's shapes and units and CrowdNav++'s constants (robot radius 0.3 m,
v_max 1 m/s, goal threshold 0.3 m, dt 0.25 s, time limit 50 s, sensing range 5 m, K = 5
predictions, humans of radius 0.3-0.5 m on a 6*sqrt(2) m circle). Human motion is constant
velocity (not ORCA): these states exercise reward code, they are not simulator output.

:func:`sample_states` starts with edge cases (first step, robot at the goal, robot overlapping a
human, every human out of range, a single human, humans standing still, a long history near the
time limit) and continues with random states, so even ``n = 8`` covers the edges.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Mapping

import numpy as np

from evonav.rewards.interface import make_inst, make_traj

if TYPE_CHECKING:
    from evonav.sim.record import EpisodeRecord

ROBOT_RADIUS = 0.3
V_MAX = 1.0
GOAL_THRESHOLD = 0.3
DT = 0.25
TIME_LIMIT = 50.0
SENSING_RANGE = 5.0
HORIZON = 5
CIRCLE_RADIUS = 6.0 * np.sqrt(2.0)


def synthetic_episode(seed: int, steps: int = 60, humans: int = 5, horizon: int = HORIZON,
                      stop_at_outcome: bool = True) -> "EpisodeRecord":
    """A seeded synthetic episode (robot heading to its goal with noise, humans crossing the
    circle at constant velocity).

    Args:
        seed: RNG seed (same seed, same episode).
        steps: maximum number of actions T.
        humans: H (>= 0).
        horizon: K, prediction steps.
        stop_at_outcome: end the episode at the first collision / success like the env does.

    Returns:
        An :class:`EpisodeRecord` with ``rewards`` all zero and ``truth_future`` equal to the
        constant-velocity prediction.
    """
    from evonav.sim.record import EpisodeRecord

    if steps < 1 or humans < 0 or horizon < 1:
        raise ValueError("need steps >= 1, humans >= 0, horizon >= 1")
    rng = np.random.default_rng(seed)
    while True:
        start, goal = rng.uniform(-6, 6, 2), rng.uniform(-6, 6, 2)
        if np.hypot(*(goal - start)) >= 8:
            break
    ang = rng.uniform(0, 2 * np.pi, humans)
    h0 = np.stack([CIRCLE_RADIUS * np.cos(ang), CIRCLE_RADIUS * np.sin(ang)], -1) + rng.uniform(
        0, 2, (humans, 2))
    hgoal = -h0
    vpref = rng.uniform(0.5, 1.5, humans)
    radius = rng.uniform(0.3, 0.5, humans)
    speed = rng.uniform(0.6, 1.0)
    n = steps + 1
    rp = np.zeros((n, 2))
    rv = np.zeros((n, 2))
    hp = np.zeros((n, humans, 2))
    hv = np.zeros((n, humans, 2))
    rp[0] = start
    hp[0] = h0
    dirs = hgoal - h0
    norms = np.maximum(np.linalg.norm(dirs, axis=-1, keepdims=True), 1e-9)
    vel = dirs / norms * vpref[:, None]
    hv[:] = vel
    outcome = "timeout"
    t_end = steps
    for t in range(1, n):
        to_goal = goal - rp[t - 1]
        dist = np.hypot(*to_goal)
        v = to_goal / max(dist, 1e-9) * min(speed, dist / DT) + rng.normal(0, 0.3, 2)
        sp = np.hypot(*v)
        if sp > V_MAX:
            v = v / sp * V_MAX
        rv[t] = v
        rp[t] = rp[t - 1] + v * DT
        hp[t] = hp[t - 1] + vel * DT
        if not stop_at_outcome:
            continue
        gaps = np.hypot(*(hp[t] - rp[t]).T) - ROBOT_RADIUS - radius if humans else np.array([1.0])
        if gaps.min() < 0:
            outcome, t_end = "collision", t
            break
        if np.hypot(*(rp[t] - goal)) < GOAL_THRESHOLD:
            outcome, t_end = "success", t
            break
    n = t_end + 1
    rp, rv, hp, hv = rp[:n], rv[:n], hp[:n], hv[:n]
    rad = np.broadcast_to(radius, (n, humans)).copy()
    ks = np.arange(1, horizon + 1)[None, None, :, None] * DT
    pred = hp[:, :, None, :] + ks * hv[:, :, None, :]
    gap = np.linalg.norm(hp - rp[:, None, :], axis=-1) - ROBOT_RADIUS - rad
    return EpisodeRecord(
        seed=int(seed), setting="synthetic", dt=DT, robot_radius=ROBOT_RADIUS,
        goal_threshold=GOAL_THRESHOLD, v_max=V_MAX, sensing_range=SENSING_RANGE,
        time_limit=TIME_LIMIT, robot_start=start, robot_goal=goal, robot_pos=rp, robot_vel=rv,
        human_pos=hp, human_vel=hv, human_radius=rad,
        human_goal=np.broadcast_to(hgoal, (n, humans, 2)).copy(), visible=gap <= SENSING_RANGE,
        pred=pred, truth_future=pred.copy(), rewards=np.zeros(n), outcome=outcome,
        policy="synthetic", info={"synthetic": True})


def _kwargs_at(rec: "EpisodeRecord", t: int) -> tuple[dict[str, Any], np.ndarray]:
    """make_inst keyword arguments (copies) and traj for step t of a record."""
    kw = dict(
        robot_start=np.array(rec.robot_start), robot_goal=np.array(rec.robot_goal),
        robot_radius=rec.robot_radius, v_max=rec.v_max, goal_threshold=rec.goal_threshold,
        dt=rec.dt, step=t, time_limit=rec.time_limit, sensing_range=rec.sensing_range,
        robot_velocity=np.array(rec.robot_vel[t]),
        human_trajectories=np.array(rec.human_pos[: t + 1]),
        human_velocities=np.array(rec.human_vel[t]),
        human_radii_history=np.array(rec.human_radius[: t + 1]),
        human_visible=np.array(rec.visible[t]), human_predictions=np.array(rec.pred[t]),
    )
    return kw, np.array(rec.robot_pos[: t + 1])


def _refresh(kw: dict[str, Any], traj: np.ndarray) -> None:
    """Recompute visibility and predictions after an edit of positions."""
    hp = kw["human_trajectories"][-1]
    gap = np.hypot(*(hp - traj[-1]).T) - kw["robot_radius"] - kw["human_radii_history"][-1]
    kw["human_visible"] = gap <= kw["sensing_range"]
    k = kw["human_predictions"].shape[1]
    ks = np.arange(1, k + 1)[None, :, None] * kw["dt"]
    kw["human_predictions"] = hp[:, None, :] + ks * kw["human_velocities"][:, None, :]


def sample_state_kwargs(n: int, seed: int) -> list[tuple[dict[str, Any], np.ndarray]]:
    """Synthetic states as ``(make_inst keyword arguments, traj array)`` pairs (picklable).

    Raises:
        ValueError: ``n < 1``.
    """
    if not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n must be a positive int, got {n!r}")
    rng = np.random.default_rng(seed)
    out: list[tuple[dict[str, Any], np.ndarray]] = []

    def base(steps: int = 40, humans: int = 5, t: int | None = None) -> tuple[dict, np.ndarray]:
        rec = synthetic_episode(int(rng.integers(1 << 30)), steps=steps, humans=humans,
                                stop_at_outcome=False)
        tt = rec.num_steps if t is None else min(t, rec.num_steps)
        return _kwargs_at(rec, tt)

    # 0: the first step (traj has two rows)
    out.append(base(t=1))
    # 1: robot at its goal
    kw, tr = base()
    tr[-1] = kw["robot_goal"] + 0.05
    _refresh(kw, tr)
    out.append((kw, tr))
    # 2: robot overlapping a human (collision)
    kw, tr = base()
    kw["human_trajectories"][-1, 0] = tr[-1] + np.array([0.1, 0.0])
    _refresh(kw, tr)
    out.append((kw, tr))
    # 3: every human far outside the sensing range
    kw, tr = base()
    kw["human_trajectories"][-1] = tr[-1] + 30.0 + rng.uniform(0, 5, kw["human_trajectories"][-1].shape)
    _refresh(kw, tr)
    out.append((kw, tr))
    # 4: a single human
    out.append(base(humans=1))
    # 5: humans standing still, robot standing still
    kw, tr = base()
    kw["human_velocities"][:] = 0.0
    kw["robot_velocity"][:] = 0.0
    tr[-1] = tr[-2]
    _refresh(kw, tr)
    out.append((kw, tr))
    # 6: long history at the time limit (step 196)
    out.append(base(steps=196, humans=20, t=196))
    # 7: twenty humans, mid-episode
    out.append(base(steps=80, humans=20, t=int(rng.integers(2, 80))))
    while len(out) < n:
        out.append(base(steps=int(rng.integers(2, 120)), humans=int(rng.integers(1, 21)),
                        t=None))
    return out[:n]


def sample_states(n: int, seed: int) -> list[tuple[Mapping[str, Any], np.ndarray]]:
    """``n`` synthetic ``(inst, traj)`` pairs (read-only, through ``make_inst`` / ``make_traj``),
    edge cases first (see the module docstring). Same ``(n, seed)``, same states."""
    return [(make_inst(**kw), make_traj(tr)) for kw, tr in sample_state_kwargs(n, seed)]
