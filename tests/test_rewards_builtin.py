"""The seed and CrowdNav++ reward candidates: semantics, and equivalence with the simulator's
built-in CrowdNav++ reward on recorded episodes (and with an independent sequential
implementation written here)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from evonav.rewards import (CROWDNAV_REWARD_SOURCE, SEED_REWARD_SOURCE, EpisodeBatch,
                            SandboxPool, episode_rewards_inprocess, load_candidate,
                            synthetic_episode)
from evonav.rewards.builtin import compile_trusted
from evonav.rewards.interface import make_inst, make_traj
from evonav.rewards.samples import sample_state_kwargs

SEED_FN = compile_trusted(SEED_REWARD_SOURCE)
CROWD_FN = compile_trusted(CROWDNAV_REWARD_SOURCE)


def test_sources_are_ordinary_candidates():
    assert load_candidate(SEED_REWARD_SOURCE).func_name == "seed_reward_func"
    assert load_candidate(CROWDNAV_REWARD_SOURCE).func_name == "compute_reward"


def _state(robot_now, robot_before, humans, radii, goal=(5.0, 0.0), step=3):
    h = np.asarray(humans, float).reshape(-1, 2)
    r = np.asarray(radii, float)
    traj = np.array([[0.0, 0.0]] * (step - 1) + [robot_before, robot_now], float)[-(step + 1):]
    kw = dict(robot_start=traj[0], robot_goal=np.array(goal), robot_radius=0.3, v_max=1.0,
              goal_threshold=0.3, dt=0.25, step=step, time_limit=50.0, sensing_range=5.0,
              robot_velocity=np.zeros(2),
              human_trajectories=np.repeat(h[None], step + 1, 0) + 0.0,
              human_velocities=np.zeros_like(h),
              human_radii_history=np.repeat(r[None], step + 1, 0),
              human_visible=np.ones(len(r), bool), human_predictions=np.repeat(h[:, None], 5, 1))
    return make_inst(**kw), make_traj(traj)


def test_seed_semantics():
    # success: within goal_threshold of the goal
    assert SEED_FN(*_state((4.8, 0.0), (4.5, 0.0), [[-9, -9]], [0.3])) == 10.0
    # collision: surface distance < 0 with a *current* human position (0.3 + 0.4 > 0.6)
    assert SEED_FN(*_state((1.0, 0.0), (0.8, 0.0), [[1.6, 0.0]], [0.4])) == -20.0
    # no collision at 0.75 m centre distance with radii 0.3 + 0.4 (the listing's
    # centre-distance-below-robot-radius test would also say no; a 0.5 m gap must be safe)
    r = SEED_FN(*_state((1.0, 0.0), (0.8, 0.0), [[1.75, 0.0]], [0.4]))
    # progress: 2 * (distance to goal before - distance now) = 2 * (4.2 - 4.0)
    assert r == pytest.approx(0.4)
    # a human that *used to be* at the robot's position does not count (listing's defect)
    inst, traj = _state((1.0, 0.0), (0.8, 0.0), [[3.0, 3.0]], [0.3])
    kw = {k: (np.array(v) if isinstance(v, np.ndarray) else v) for k, v in inst.items()
          if k not in ("human_positions", "human_radii", "time")}
    kw["human_trajectories"][0] = [[1.0, 0.0]]
    inst2 = make_inst(**kw)
    assert SEED_FN(inst2, traj) == pytest.approx(0.4)


def test_seed_and_crowdnav_accept_every_sample_state():
    for kw, tr in sample_state_kwargs(40, seed=11):
        for fn in (SEED_FN, CROWD_FN):
            v = fn(make_inst(**kw), make_traj(tr))
            assert isinstance(v, float) and math.isfinite(v)


# ------------------------------------------------------------------ independent reference
def crowdnav_sequential(rec) -> np.ndarray:
    """CrowdNav++'s train-phase reward, written as the env runs it: one pass over the episode
    with a stateful potential (crowdnav.md 2.1), on the post-action state of each step."""
    goal = np.asarray(rec.robot_goal)
    potential = -np.linalg.norm(rec.robot_pos[0] - goal)
    max_steps = math.ceil((rec.time_limit - 1.0) / rec.dt - 1e-9)
    out = []
    for t in range(1, rec.num_steps + 1):
        p = rec.robot_pos[t]
        d = np.linalg.norm(rec.human_pos[t] - p, axis=1) - rec.robot_radius - rec.human_radius[t]
        dmin = d.min() if d.size else np.inf
        fut = 0.0
        vis = rec.visible[t]
        for k in range(rec.pred.shape[2]):
            close = np.linalg.norm(rec.pred[t][vis][:, k] - p, axis=-1) < rec.robot_radius + 0.3
            if close.any():
                fut = -20.0 / 2 ** (k + 2)
                break
        if t >= max_steps:
            r = 0.0
        elif dmin < 0:
            r = -20.0
        elif np.linalg.norm(p - goal) < rec.goal_threshold:
            r = 10.0
        elif dmin < 0.25:
            r = (dmin - 0.25) * 10 * rec.dt
        else:
            cur = -np.linalg.norm(p - goal)
            r = 2 * (cur - potential)
            potential = cur
        out.append(r + fut)
    return np.array(out)


def _dangerous_episodes():
    """Synthetic episodes with danger steps followed by normal steps (the potential case)."""
    eps = []
    for s in range(40):
        rec = synthetic_episode(s, steps=60, humans=12)
        d = (np.linalg.norm(rec.human_pos - rec.robot_pos[:, None], axis=-1) - rec.robot_radius
             - rec.human_radius).min(axis=1)
        danger = (d >= 0) & (d < 0.25)
        if danger[1:-1].any():
            eps.append(rec)
    assert len(eps) >= 3
    return eps


def test_crowdnav_matches_independent_sequential_reference():
    for rec in _dangerous_episodes():
        np.testing.assert_allclose(episode_rewards_inprocess(CROWD_FN, rec),
                                   crowdnav_sequential(rec), rtol=0, atol=1e-12)


def test_crowdnav_timeout_step():
    rec = synthetic_episode(7, steps=196, humans=0, stop_at_outcome=False)
    r = episode_rewards_inprocess(CROWD_FN, rec)
    assert r[-1] == 0.0 and r[-2] != 0.0
    np.testing.assert_allclose(r, crowdnav_sequential(rec), atol=1e-12)


# ------------------------------------------------------------------ against the simulator
def _sim_records(setting: str, n: int, human_num: int, zero_action_envs: int = 0):
    env_mod = pytest.importorskip("evonav.sim.env", reason="simulator not available")
    from evonav.sim.config import SimConfig

    cfg = SimConfig.preset(setting, human_num=human_num)
    env = env_mod.CrowdNavVecEnv(4, cfg, seeds=list(range(500, 500 + n)), record=True)
    obs = env.reset()
    rng = np.random.default_rng(1)
    for _ in range(600):
        if env.all_inactive:
            break
        node = obs["robot_node"].reshape(4, -1)
        a = node[:, 3:5] - node[:, 0:2]
        a = a / np.maximum(np.linalg.norm(a, axis=1, keepdims=True), 1e-9) * 0.9
        a = a + rng.normal(0.0, 0.6, a.shape)
        a[:zero_action_envs] = 0.0
        obs, _, _, _ = env.step(a)
    return env.pop_records()


@pytest.mark.parametrize("setting,humans,still", [("random", 20, 0), ("no_random", 5, 2)])
def test_crowdnav_reproduces_simulator_reward(setting, humans, still):
    recs = _sim_records(setting, 12, humans, still)
    assert len(recs) == 12
    outcomes = {r.outcome for r in recs}
    n_danger = 0
    for rec in recs:
        mine = episode_rewards_inprocess(CROWD_FN, rec)
        np.testing.assert_array_equal(mine, rec.rewards[1:])  # bit for bit
        np.testing.assert_allclose(crowdnav_sequential(rec), rec.rewards[1:], atol=1e-12)
        d = (np.linalg.norm(rec.human_pos - rec.robot_pos[:, None], axis=-1) - rec.robot_radius
             - rec.human_radius).min(axis=1)
        n_danger += int(((d >= 0) & (d < 0.25))[1:].sum())
    assert n_danger > 0, "no danger steps: the potential rule was not exercised"
    assert len(outcomes) >= 2, outcomes


def test_crowdnav_through_the_sandbox_matches_simulator():
    recs = _sim_records("random", 4, 10)
    with SandboxPool(workers=1) as pool:
        res = pool.evaluate(load_candidate(CROWDNAV_REWARD_SOURCE), EpisodeBatch.from_records(recs))
    assert res.ok, res.error
    for got, rec in zip(res.rewards, recs):
        np.testing.assert_array_equal(got, rec.rewards[1:])
