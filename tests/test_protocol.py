"""Final-evaluation protocol (evonav.rl.protocol) on a tiny budget with the real simulator and
the real training path: held-out manifest, fresh seeds, tidy rows, caching, resume after a kill."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from evonav.params import load_preset
from evonav.rl.protocol import (
    METRICS, Method, ProtocolConfig, config_from_params, methods_from_params, plan,
    run_protocol, search_seeds, summarize_protocol,
)
from evonav.sim.manifest import check_disjoint, make_manifest

TINY_ALGO = {"preset": "ppo_laptop", "num_envs": 2, "n_steps": 16, "n_minibatches": 2, "n_epochs": 1}


def tiny_cfg(tmp: Path, seeds=(1000, 1001), **kw) -> ProtocolConfig:
    d = dict(train_seeds=tuple(seeds), train_steps=32, algo=TINY_ALGO, train_human_num=5,
             human_nums=(5, 10), episodes=2, sim={"human_num": 10, "max_human_num": 10}, search_seeds=(0,),
             workers=2, timeout_s=300, cache_dir=str(tmp / "cache"), preset="test")
    d.update(kw)
    return ProtocolConfig(**d)


CROWDNAV = Method("crowdnav", "CrowdNav++", "builtin:crowdnav", "crowdnav_laptop")


def test_seeds_must_be_fresh_and_manifest_held_out() -> None:
    with pytest.raises(ValueError, match="fresh seeds"):
        ProtocolConfig(train_seeds=(0, 1000), train_steps=1, algo="ppo_laptop", train_human_num=5,
                       human_nums=(5,), episodes=1, search_seeds=(0,))
    # the evaluation manifest is disjoint from every manifest the searches select on
    for name in ("smoke", "laptop", "workstation", "paper"):
        p = load_preset(name)
        cfg = config_from_params(p)
        assert not set(cfg.train_seeds) & set(search_seeds(p)), name
        test = make_manifest("test", cfg.episodes)
        check_disjoint(test, make_manifest("stage2", p["stage2"]["eval_episodes"]),
                       make_manifest("stage3", p["stage3"]["eval_episodes"]),
                       make_manifest("dataset", p["collect"]["scenarios"]))
        assert cfg.train_steps == int(p["final_eval"]["train_steps"] or p["stage3"]["train_steps"])
        ms = methods_from_params(p, ["crowdnav", "dsrnn", "evonav"])
        assert [m.label for m in ms] == ["CrowdNav++", "DS-RNN", "EvoNav"]
        assert ms[1].reward == "builtin:crowdnav_nopred" and "dsrnn" in ms[1].policy
        # trainings run on the recipe's device and under the project's sandbox settings
        assert cfg.device == p["stage3"].get("device", "cpu"), name
        assert cfg.limits["require"] == p["sandbox"]["require"], name


def test_device_and_sandbox_reach_the_trainings(monkeypatch, tmp_path: Path) -> None:
    """config_from_params takes stage3's device and the top-level sandbox group; _train hands
    both to every TrainTask (captured, nothing is trained)."""
    import dataclasses

    import evonav.rl.protocol as proto
    import evonav.rl.workers as workers

    p = load_preset("smoke")
    p["stage3"]["device"] = "auto"
    p["sandbox"] = {**p["sandbox"], "uid_base": 310000}
    cfg = config_from_params(p)
    assert cfg.device == "auto" and cfg.limits["uid_base"] == 310000
    seen = {}

    def fake_run(tasks, **kw):
        seen["tasks"], seen["limits"] = list(tasks), kw["limits"]
        return {}

    monkeypatch.setattr(workers, "run_trainings", fake_run)
    cfg = dataclasses.replace(cfg, cache_dir=str(tmp_path))
    runs = plan(cfg, methods_from_params(p, ["crowdnav"]), ["random"])
    proto._train(cfg, runs, log=lambda m: None)
    assert seen["tasks"] and all(t.device == "auto" for t in seen["tasks"])
    assert seen["limits"]["uid_base"] == 310000


def test_file_reward_digest_and_missing_file(tmp_path: Path) -> None:
    m = Method("evonav", "EvoNav", f"file:{tmp_path}/{{setting}}/best/reward.py", "crowdnav_laptop")
    with pytest.raises(FileNotFoundError, match="no reward file"):
        m.reward_for("random")
    (tmp_path / "random" / "best").mkdir(parents=True)
    (tmp_path / "random" / "best" / "reward.py").write_text("def compute_reward(inst, traj):\n    return 0.0\n")
    spec, dig = m.reward_for("random")
    assert spec["kind"] == "candidate" and "compute_reward" in spec["source"] and len(dig) == 16
    # the key changes with the reward, the seed and the setting
    cfg = tiny_cfg(tmp_path)
    keys = {r.key for r in plan(cfg, [m, CROWDNAV], ["random"])}
    assert len(keys) == 4
    # and with the budget
    longer = Method("crowdnav", "CrowdNav++", "builtin:crowdnav", "crowdnav_laptop", train_steps=64)
    assert not {r.key for r in plan(cfg, [longer], ["random"])} & keys
    assert cfg.steps_for(longer) == 64 and cfg.steps_for(CROWDNAV) == 32


def test_protocol_tiny_run_cache_and_summary(tmp_path: Path) -> None:
    cfg = tiny_cfg(tmp_path, seeds=(1000,), episodes=1)
    logs: list[str] = []
    tidy = run_protocol(cfg, [CROWDNAV], ["random"], tmp_path / "out", log=logs.append)
    assert len(tidy) == 1 * 2  # 1 seed x 2 H
    assert set(tidy["train_seed"]) == {1000} and set(tidy["H"]) == {5, 10}
    assert tidy["ok"].all() and (tidy["episodes"] == 1).all()
    for col in ("reward_digest", "run_folder", "preset", "algo", "run_key", "manifest"):
        assert tidy[col].notna().all(), col
    for folder in tidy["run_folder"].unique():
        ep = pd.read_csv(Path(folder) / "episodes.csv")
        assert set(ep["seed"]) == set(make_manifest("test", 1).seeds)  # held-out test seeds
        assert (Path(folder) / "model.zip").is_file()
    # a second call trains nothing and returns the same numbers
    logs.clear()
    again = run_protocol(cfg, [CROWDNAV], ["random"], tmp_path / "out2", log=logs.append)
    assert "final_eval: 1 runs, 1 cached" in logs, logs
    assert not any(m.startswith("  trained") for m in logs)
    pd.testing.assert_frame_equal(again.drop(columns="run_folder"), tidy.drop(columns="run_folder"))
    # one more seed: only that one trains; mean, std and 95 % interval over the two seeds
    logs.clear()
    cfg2 = tiny_cfg(tmp_path, seeds=(1000, 1001), episodes=1)
    tidy2 = run_protocol(cfg2, [CROWDNAV], ["random"], tmp_path / "out3", log=logs.append)
    assert sum(m.startswith("  trained") for m in logs) == 1
    s = summarize_protocol(tidy2)
    assert len(s) == 2 and (s["n_seeds"] == 2).all()
    assert {f"{m}_lo" for m in METRICS} <= set(s.columns)
    row = s[s["H"] == 5].iloc[0]
    pl = tidy2[tidy2["H"] == 5]["PL"]
    assert row["PL"] == pytest.approx(pl.mean()) and row["PL_std"] == pytest.approx(pl.std())


KILL_SCRIPT = """
import sys, json
from pathlib import Path
sys.path.insert(0, {repo!r})
from tests.test_protocol import tiny_cfg, CROWDNAV
from evonav.rl.protocol import run_protocol
tmp = Path({tmp!r})
cfg = tiny_cfg(tmp, seeds=(1000, 1001, 1002), workers=1)
run_protocol(cfg, [CROWDNAV], ["random"], tmp / "out", log=lambda m: print(m, flush=True))
"""


@pytest.mark.slow
def test_resume_after_kill(tmp_path: Path, repo_root: Path) -> None:
    """Kill a protocol run after its first training finished; the rerun reuses that training.
    (Marked slow: about a minute of trainings; measured passing on this branch.)"""
    script = KILL_SCRIPT.format(repo=str(repo_root), tmp=str(tmp_path))
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True,
                            start_new_session=True)
    ck = tmp_path / "cache" / "checkpoints"
    t0 = time.time()
    while time.time() - t0 < 240 and not (ck.is_dir() and any(ck.glob("*.json"))):
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done = sorted(ck.glob("*.json"))
    assert len(done) >= 1, "no training finished before the kill"
    first = json.loads(done[0].read_text())["task_id"]
    logs: list[str] = []
    cfg = tiny_cfg(tmp_path, seeds=(1000, 1001, 1002), workers=1)
    tidy = run_protocol(cfg, [CROWDNAV], ["random"], tmp_path / "out", log=logs.append)
    trained = [m for m in logs if m.startswith("  trained")]
    assert len(trained) == 3 - len(done) or len(trained) <= 2
    assert not any(first in m for m in trained), "a finished training ran again"
    assert len(tidy) == 3 * 2 and tidy["ok"].all()


def test_with_setting_plumbs_one_setting() -> None:
    from evonav.stages._common import with_setting

    p = load_preset("laptop")
    q = with_setting(p, "no_random")
    assert q["sim"]["setting"] == "no_random" and q["setting"] == "no_random"
    assert q["stage1"]["dataset"] == "data/trajectories/no_random"
    assert q["stage2"]["input"] == "out/stage1/no_random/population.json"
    assert q["stage3"]["input"] == "out/stage2/no_random/population.json"
    assert p["stage2"]["input"] == "out/stage1/{setting}/population.json"  # not mutated
    assert with_setting(p, None)["setting"] == p["settings"][0]
    with pytest.raises(ValueError, match="unknown setting"):
        with_setting(p, "foggy")
    from evonav.search.stage3 import config_from_params

    assert config_from_params(q).sim["setting"] == "no_random"  # trainings and evaluations follow


@pytest.mark.parametrize("failure, retried", [
    ({"kind": "crash", "message": "training worker killed by signal SIGKILL"}, True),
    ({"kind": "internal", "message": "PermissionError: [Errno 13] Permission denied"}, True),
    ({"kind": "timeout", "message": "training ran past its 300 s wall-clock limit",
      "limit": "training_wall_clock"}, True),
    ({"kind": "exception", "message": "ZeroDivisionError: division by zero"}, False),
    ({"kind": "wrong_type", "message": "returned a str"}, False),
    ({"kind": "non_finite", "message": "returned nan"}, False),
    ({"kind": "memory", "message": "the training ran out of its memory allowance"}, False),
    ({"kind": "timeout", "message": "a single reward call ran past its limit"}, False),
])
def test_cached_failures_retry_only_when_the_infrastructure_failed(monkeypatch, tmp_path: Path,
                                                                  failure, retried) -> None:
    """A cached failure of the machinery (crash, internal, the training's wall clock) trains
    again on the next call; one the candidate caused stays cached (trainings are faked)."""
    import evonav.rl.workers as workers
    from evonav.rl.train import TrainResult

    calls: list[list[str]] = []

    def fake_run(tasks, **kw):
        assert kw["retry_failed"] is workers.infrastructure_failure
        calls.append([t.task_id for t in tasks])
        out = {}
        for t in tasks:
            out[t.task_id] = TrainResult.failed(failure["kind"], failure["message"],
                                                reward="cand", reward_kind="candidate")
            out[t.task_id].failure.update(failure)
        return out

    monkeypatch.setattr(workers, "run_trainings", fake_run)
    (tmp_path / "r.py").write_text("def compute_reward(inst, traj):\n    return 0.0\n")
    cand = Method("cand", "Cand", f"file:{tmp_path}/r.py", "crowdnav_laptop")
    cfg = tiny_cfg(tmp_path, seeds=(1000,))
    first = run_protocol(cfg, [cand], ["random"], tmp_path / "out")
    assert not first["ok"].any() and calls == [[plan(cfg, [cand], ["random"])[0].task_id]]
    logs: list[str] = []
    run_protocol(cfg, [cand], ["random"], tmp_path / "out2", log=logs.append)
    assert calls[1] == (calls[0] if retried else []), calls
    assert f"final_eval: 1 runs, {0 if retried else 1} cached" in logs, logs
