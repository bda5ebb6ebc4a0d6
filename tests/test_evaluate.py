"""Evaluation runner and the baselines_classical stage."""

from __future__ import annotations

import copy
import json

import numpy as np
import pandas as pd
import pytest
from metrics_helpers import episode_a, episode_b, episode_c

from evonav.sim.config import SimConfig
from evonav.sim.evaluate import eval_phase_config, evaluate_episodes, evaluate_policy, reset_starts
from evonav.sim.manifest import crowdnav_manifest, make_manifest
from evonav.sim.scenarios import episode_rng, sample_robot


def _fake_runner(calls):
    """A run_episodes stand-in: hand-built episodes a, b, c for seeds given in that order."""
    protos = [episode_a(), episode_b(), episode_c()]

    def run(policy, seeds, config, batch_size, record):
        calls.append(dict(seeds=list(seeds), config=config, batch_size=batch_size, record=record))
        out = []
        for i, s in enumerate(seeds):
            r = copy.deepcopy(protos[i % 3])
            r.seed = int(s)
            r.policy = ""
            out.append(r)
        return out

    return run


def test_evaluate_with_injected_runner():
    calls: list = []
    seeds = [11, 12, 13]
    cfg = SimConfig.preset("no_random", human_num=5)
    seen = []
    ev = evaluate_episodes(object(), seeds, cfg, policy_name="hand", run_episodes=_fake_runner(calls),
                           on_record=lambda r: seen.append(r.seed), keep_records=True, batch_size=2)
    c = calls[0]
    assert c["seeds"] == seeds and c["record"] is True and c["batch_size"] == 2
    assert c["config"].compute_truth and c["config"].danger_zone == "future"
    assert c["config"].human_num == 5 and c["config"].setting == "no_random"
    assert seen == seeds and [r.policy for r in ev.records] == ["hand"] * 3
    assert list(ev.episodes["seed"]) == seeds
    # episodes a, b, c: see tests/test_metrics.py::test_aggregate_three_episodes
    s = ev.summary
    assert list(s["H"]) == [1, 2]  # grouped by setting/policy/H: a has 2 humans, b and c 1
    assert list(s["episodes"]) == [2, 1] and s["SR"].tolist() == [0.0, 1.0]
    df, summary = evaluate_policy(object(), seeds, cfg, policy_name="hand",
                                  run_episodes=_fake_runner([]))
    pd.testing.assert_frame_equal(df, ev.episodes)
    pd.testing.assert_frame_equal(summary, ev.summary)


def test_crowdnav_compat_uses_the_auto_reset_start():
    cfg = SimConfig.preset("random")
    seeds = [7]
    ev = evaluate_episodes(object(), seeds, cfg, crowdnav_compat=True,
                           run_episodes=_fake_runner([]))
    start8 = sample_robot(episode_rng(8), cfg)[0]
    assert np.allclose(reset_starts(seeds, cfg)[0], start8)
    rp = episode_a().robot_pos
    expected = 10.0 + np.linalg.norm(start8 - rp[-2])  # first three steps 5+0+5, then the jump
    assert ev.episodes["path_length_m"].iloc[0] == pytest.approx(expected)


def test_evaluate_rejects_bad_input():
    cfg = SimConfig.preset("random")
    with pytest.raises(ValueError, match="not distinct"):
        evaluate_episodes(object(), [1, 1], cfg, run_episodes=_fake_runner([]))
    with pytest.raises(ValueError, match="no seeds"):
        evaluate_episodes(object(), [], cfg, run_episodes=_fake_runner([]))

    def short(policy, seeds, config, batch_size, record):
        return _fake_runner([])(policy, seeds[:-1], config, batch_size, record)

    with pytest.raises(RuntimeError, match="returned 1 episodes for 2"):
        evaluate_episodes(object(), [1, 2], cfg, run_episodes=short)
    # the CrowdNav++ replay manifest is allowed to repeat seeds
    ev = evaluate_episodes(object(), crowdnav_manifest(3), cfg, run_episodes=_fake_runner([]))
    assert list(ev.episodes["seed"]) == [1425, 1427, 1429]


def test_eval_phase_config_keeps_the_rest():
    cfg = SimConfig.preset("no_random", human_num=10, predictor="const_vel")
    e = eval_phase_config(cfg)
    assert e.compute_truth and e.danger_zone == "future" and e.predictor == "const_vel"
    assert e.replace(compute_truth=False, danger_zone="circle") == cfg
    assert make_manifest("test", 3).seeds == (100_000, 100_001, 100_002)
    json.dumps(make_manifest("test", 3).to_dict())
