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
    expected = 11.0 + np.linalg.norm(start8 - rp[-1])  # the whole path, then the reset jump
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


# ------------------------------------------------------------------ with the real simulator
def test_real_rollout_is_deterministic_and_batch_independent():
    cfg = SimConfig.preset("random", human_num=5)
    seeds = make_manifest("test", 4)
    a = evaluate_episodes("orca", seeds, cfg, batch_size=1, keep_records=True)
    b = evaluate_episodes("orca", seeds, cfg, batch_size=3, chunk_size=2)
    pd.testing.assert_frame_equal(a.episodes, b.episodes)
    assert list(a.episodes["policy"]) == ["orca"] * 4 and set(a.episodes["H"]) == {5}
    for r in a.records:  # the test phase really recorded the humans' true future
        assert r.truth_future is not None and r.truth_future.shape[2] == cfg.predict_steps
    # metrics assume truth_future[t, :, 0] is where the humans really are at state t + 1
    # (except a human respawned in that step, which jumps)
    for r in a.records:
        moved = np.linalg.norm(r.human_pos[1:] - r.human_pos[:-1], axis=-1)
        ok = moved < 1.0
        err = np.linalg.norm(r.truth_future[:-1, :, 0] - r.human_pos[1:], axis=-1)
        assert ok.mean() > 0.9 and err[ok].max() < 1e-9


def _stage_params(tmp_path, **bc):
    return {"preset": "test", "seed": 0, "sim": {"human_num": 20, "max_human_num": 20},
            "eval": {"episodes": 3, "human_num": 5},
            "baselines_classical": {"settings": ["random", "no_random"],
                                    "policies": ["orca", "social_force"], "gifs": 0, **bc}}


def test_stage_writes_tables_metrics_and_run_record(tmp_path):
    from evonav.stages import baselines_classical as st

    out = tmp_path / "deep" / "bc"
    res = st.run(_stage_params(tmp_path), str(out))
    for f in ("episodes.csv", "summary.csv", "summary.md", "metrics.json", "manifest.json",
              "run.json"):
        assert (out / f).is_file(), f
    ep = pd.read_csv(out / "episodes.csv")
    assert len(ep) == 3 * 2 * 2 and set(ep["H"]) == {5}
    assert set(zip(ep["setting"], ep["policy"])) == {
        ("random", "orca"), ("random", "social_force"), ("no_random", "orca"),
        ("no_random", "social_force")}
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics == res["metrics"]
    for pol in ("orca", "social_force"):
        for s in ("random", "no_random"):
            k = f"{pol}.{s}"
            assert metrics[f"{k}.episodes"] == 3
            assert metrics[f"{k}.SR"] + metrics[f"{k}.CR"] + metrics[f"{k}.TR"] == pytest.approx(1)
    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "ok" and run["stage"] == "baselines_classical"
    assert run["seeds"]["manifest"]["first"] == 100_000
    assert res["gifs"] == []


def test_stage_gif_and_bad_params(tmp_path):
    from PIL import Image

    from evonav.stages import baselines_classical as st

    p = _stage_params(tmp_path, settings=["no_random"], policies=["social_force"], gifs=1)
    p["eval"]["episodes"] = 1
    res = st.run(p, str(tmp_path / "o"))
    (gif,) = res["gifs"]
    assert gif.endswith("social_force_no_random_seed100000.gif")
    steps = int(pd.read_csv(tmp_path / "o" / "episodes.csv")["steps"].iloc[0])
    assert Image.open(gif).n_frames == len(range(0, steps + 1, st.GIF_STRIDE)) + (steps % st.GIF_STRIDE != 0)
    assert (tmp_path / "o" / "gifs" / "social_force_no_random_seed100000.png").is_file()
    bad = _stage_params(tmp_path, policies=["dwa"])
    with pytest.raises(ValueError, match="unknown"):
        st.run(bad, str(tmp_path / "bad"))
    bad = _stage_params(tmp_path)
    bad["sim"]["speed_of_light"] = 1
    with pytest.raises(ValueError, match="unknown SimConfig keys"):
        st.run(bad, str(tmp_path / "bad"))
    assert not (tmp_path / "bad").exists()  # rejected before anything is written


def test_summary_markdown_cells_are_the_frame_values():
    """``summary.md``: header, rule, one pipe row per frame row; ints stay ints next to strings,
    an all-numeric frame shows its common dtype (float), as DataFrame.values gives it."""
    from evonav.stages.baselines_classical import _markdown

    df = pd.DataFrame({"setting": ["random", "no_random"], "H": [20, 5],
                       "SR [%]": ["90.00 ± 1.00", "n/a"]})
    assert _markdown(df) == ("| setting | H | SR [%] |\n|---|---|---|\n"
                             "| random | 20 | 90.00 ± 1.00 |\n| no_random | 5 | n/a |\n")
    assert _markdown(pd.DataFrame({"H": [20], "x": [0.5]})) == "| H | x |\n|---|---|\n| 20.0 | 0.5 |\n"
    assert _markdown(pd.DataFrame(columns=["a"])) == "| a |\n|---|\n"
