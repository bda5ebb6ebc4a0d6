"""Hand-built EpisodeRecords for the metrics / render / evaluate tests (no simulator needed)."""

from __future__ import annotations

import numpy as np

from evonav.sim.record import EpisodeRecord

FAR = 50.0


def make_record(robot_pos, human_pos, human_radius, outcome, *, truth_d=None, seed=0,
                setting="random", policy="hand", dt=0.25, K=2, time_limit=50.0,
                goal=None, rewards=None) -> EpisodeRecord:
    """Build a record from explicit positions.

    robot_pos: (T+1, 2). human_pos: (H, 2) static or (T+1, H, 2). human_radius: (H,).
    truth_d: {(t, h, k): d} places human h's true future position k (0-based) at
    robot_pos[t] + (d, 0); every other future position is far away (50, 50).
    """
    rp = np.asarray(robot_pos, dtype=float)
    T1 = rp.shape[0]
    hp = np.asarray(human_pos, dtype=float)
    if hp.ndim == 2:
        hp = np.repeat(hp[None], T1, axis=0)
    H = hp.shape[1]
    hr = np.repeat(np.asarray(human_radius, dtype=float)[None], T1, axis=0)
    tf = np.full((T1, H, K, 2), FAR)
    for (t, h, k), d in (truth_d or {}).items():
        tf[t, h, k] = rp[t] + np.array([d, 0.0])
    vel = np.zeros_like(rp)
    vel[1:] = np.diff(rp, axis=0) / dt
    return EpisodeRecord(
        seed=seed, setting=setting, dt=dt, robot_radius=0.3, goal_threshold=0.3, v_max=1.0,
        sensing_range=5.0, time_limit=time_limit, robot_start=rp[0].copy(),
        robot_goal=np.asarray(goal if goal is not None else rp[-1], dtype=float),
        robot_pos=rp, robot_vel=vel, human_pos=hp, human_vel=np.zeros_like(hp),
        human_radius=hr, human_goal=-hp, visible=np.ones((T1, H), dtype=bool),
        pred=tf.copy(), truth_future=tf,
        rewards=np.zeros(T1) if rewards is None else np.asarray(rewards, dtype=float),
        outcome=outcome, policy=policy)


def episode_a() -> EpisodeRecord:
    """Success, T=4, two humans. Path 5+0+5+1 = 11 m. Future distances: t=0 0.1 (reset, never
    counts), t=1 min(0.5, 0.45)=0.45 (intrusion), t=2 min(0.7, 0.65) (none), t=3 0.2 via k=1
    (intrusion), t=4 0.0 (terminal, never counts). Human 0 at (6,12) r=0.3: closest centre
    distance 3 m (from (6,9)); gap 3-0.3-0.3 = 2.4 m."""
    return make_record(
        [(0, 0), (3, 4), (3, 4), (6, 8), (6, 9)], [(6, 12), (100, 100)], [0.3, 0.3], "success",
        truth_d={(0, 0, 0): 0.1, (1, 0, 0): 0.5, (1, 1, 1): 0.45, (2, 0, 0): 0.7, (2, 1, 0): 0.65,
                 (3, 0, 0): 0.9, (3, 0, 1): 0.2, (4, 0, 0): 0.0},
        seed=1, rewards=[0, 1, 2, 3, 4])


def episode_b() -> EpisodeRecord:
    """Collision, T=2: path 2 m; human at (0, 2.5) r=0.4 -> min distance 0.5 m, gap -0.2 m;
    intrusion at t=1 (0.3 m); t=2 is terminal."""
    return make_record([(0, 0), (0, 1), (0, 2)], [(0, 2.5)], [0.4], "collision",
                       truth_d={(1, 0, 0): 0.3, (2, 0, 0): 0.1}, seed=2)


def episode_c() -> EpisodeRecord:
    """Timeout, T=3, robot standing at the origin: path 0; human at (1, 0) r=0.3 -> min 1 m,
    gap 0.4 m; all future positions >= 0.6 m away (0.6 itself is not an intrusion)."""
    return make_record([(0, 0)] * 4, [(1, 0)], [0.3], "timeout",
                       truth_d={(1, 0, 0): 0.6, (2, 0, 1): 1.0}, seed=3)
