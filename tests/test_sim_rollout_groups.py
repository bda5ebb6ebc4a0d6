"""Several (seeds, config) groups in lock step give each group's separate results exactly."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from evonav.sim.config import SimConfig
from evonav.sim.evaluate import evaluate_episode_groups, evaluate_episodes
from evonav.sim.rollout import WorldGroup, run_episode_groups, run_episodes
from evonav.sim.world import World


class GoalSeeker:
    """Heads for the goal, slowing near humans: reads observations only (robot_node columns 0-1
    position, 3-4 goal; spatial_edges columns 0-1 the closest detected human)."""

    name = "goal_seeker"
    acts_on_observations = True

    def reset(self, world, env_ids) -> None:
        pass

    def act(self, world) -> np.ndarray:
        out = np.zeros((world.num_envs, 2))
        ids = np.flatnonzero(world.active)
        if ids.size:
            o = world.observe(ids)
            d = (o["robot_node"][:, 3:5] - o["robot_node"][:, 0:2]).astype(np.float64)
            near = np.linalg.norm(o["spatial_edges"][:, 0, :2], axis=1) * o["visible_masks"][:, 0]
            speed = np.where((near > 0) & (near < 1.5), 0.4, 1.0)
            out[ids] = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9) * speed[:, None]
        return out


def _cfg(h: int) -> SimConfig:
    return SimConfig.preset("random", human_num=h, max_human_num=12, compute_truth=True)


def test_groups_equal_separate_runs() -> None:
    groups = [(list(range(10, 17)), _cfg(3)), (list(range(20, 23)), _cfg(12)), ([], _cfg(5))]
    got = run_episode_groups(GoalSeeker(), groups, batch_size=4)
    assert [len(g) for g in got] == [7, 3, 0]
    for (seeds, cfg), recs in zip(groups, got):
        ref = run_episodes(GoalSeeker(), seeds, cfg, batch_size=4)
        assert [r.seed for r in recs] == seeds
        for a, b in zip(ref, recs):
            for f in ("robot_pos", "human_pos", "truth_future", "rewards"):
                np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
            assert a.outcome == b.outcome


def test_evaluate_episode_groups_equals_evaluate_episodes() -> None:
    seeds = list(range(30, 36))
    cfgs = [_cfg(4), _cfg(10)]
    evs = evaluate_episode_groups(GoalSeeker(), seeds, cfgs, batch_size=3, chunk_size=4,
                                  keep_records=True)
    for cfg, ev in zip(cfgs, evs):
        ref = evaluate_episodes(GoalSeeker(), seeds, cfg, batch_size=3, chunk_size=4)
        pd.testing.assert_frame_equal(ev.episodes, ref.episodes, check_exact=True)
        assert [r.seed for r in ev.records] == seeds


def test_world_group_view_and_errors() -> None:
    w1, w2 = World(_cfg(3), 2), World(_cfg(12), 3)
    w1.reset([0, 1], [1, 2])
    w2.reset([0, 1, 2], [3, 4, 5])
    g = WorldGroup([w1, w2])
    assert g.num_envs == 5 and g.active.all()
    obs = g.observe([4, 0, 2])
    for k, v in obs.items():
        np.testing.assert_array_equal(v[0], w2.observe([2])[k][0])
        np.testing.assert_array_equal(v[1], w1.observe([0])[k][0])
        np.testing.assert_array_equal(v[2], w2.observe([0])[k][0])
    with pytest.raises(ValueError, match="observation shape"):
        WorldGroup([w1, World(SimConfig.preset("random", human_num=3, max_human_num=5), 1)])
    with pytest.raises(ValueError, match="acts on observations"):
        run_episode_groups("orca", [([1], _cfg(3)), ([2], _cfg(4))])
