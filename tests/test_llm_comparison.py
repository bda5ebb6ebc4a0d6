"""Stage ``llm_comparison``: one reachable configuration (the local fake chat server), one
unreachable (connection refused on a free port: reported not run, the other rows still made) and
one replayed from the reachable one's recorded transcript (no server); the real Stage I runs,
the protocol call is replaced by a fake that derives numbers from the reward code (so a row's SR
traces to its winner), and one test (marked slow) runs the real protocol on a tiny budget."""

from __future__ import annotations

import hashlib
import json
import re
import socket

import numpy as np
import pandas as pd
import pytest

from evonav.data.collect import collect_dataset
from evonav.llm.fake_server import FakeChatServer
from evonav.stages._reach import server_reachable
from evonav.params import load_preset
from evonav.report import llm_comparison as rl
from evonav.rl.protocol import METRICS
from evonav.stages import llm_comparison as lc

PRICES = {"fake-model": {"prompt_per_1k": 0.001, "completion_per_1k": 0.002}}


def responder(req):
    """Valid reward code whose progress weight depends on the request (distinct candidates)."""
    w = 1.0 + int(hashlib.sha256(json.dumps(req["messages"]).encode()).hexdigest()[:4], 16) / 65536
    return ("```python\nimport numpy as np\n\n\ndef compute_reward(inst, traj):\n"
            "    goal = inst['robot_goal']\n    cur, prev = traj[-1], traj[-2]\n"
            "    d = float(np.hypot(cur[0] - goal[0], cur[1] - goal[1]))\n"
            "    if d < inst['goal_threshold']:\n        return 10.0\n"
            "    d0 = float(np.hypot(prev[0] - goal[0], prev[1] - goal[1]))\n"
            f"    return {w:.4f} * (d0 - d)\n```")


def free_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    folder = tmp_path_factory.mktemp("data")
    collect_dataset("random", 2, 4).save(folder)
    return folder


def _params(dataset, tmp_path, runs, stages=1):
    p = load_preset("smoke")
    p["stage1"] = dict(p["stage1"], dataset=str(dataset), population=3, generations=1, workers=1)
    p["stage2"] = dict(p["stage2"], population=2)
    p["final_eval"] = dict(p["final_eval"], cache_dir=str(tmp_path / "cache"))
    p["llm_comparison"] = {"stages": stages, "setting": None, "reach_timeout_s": 2.0,
                           "baseline": "crowdnav", "runs": runs}
    return p


def fake_final_eval(cfg, methods, settings, outdir, log):
    """Tidy rows like the protocol's; SR is a function of the reward's code."""
    rows = []
    for m in methods:
        spec, dig = m.reward_for(settings[0])
        base = int(dig[:6], 16) / 0xFFFFFF
        for seed in cfg.train_seeds:
            for h in cfg.human_nums:
                rows.append({"method": m.key, "label": m.label, "setting": settings[0], "H": h,
                             "train_seed": seed, "ok": True,
                             **{k: base if k == "SR" else 0.1 for k in METRICS},
                             "SR": round(base * 0.5 + 0.01 * (seed - 1000), 6),
                             "run_key": f"{dig}{seed}", "reward_digest": dig})
    tidy = pd.DataFrame(rows)
    outdir.mkdir(parents=True, exist_ok=True)
    tidy.to_csv(outdir / "tidy.csv", index=False)
    return tidy


def test_reachability_check():
    ok, why = server_reachable(f"http://127.0.0.1:{free_port()}/v1", 1.0)
    assert not ok and "not reachable" in why
    assert server_reachable(None) == (False, "no server configured (base_url is null)")
    with FakeChatServer() as srv:
        assert server_reachable(srv.base_url, 1.0) == (True, "")


def test_reachable_unreachable_and_replayed_rows(dataset, tmp_path, monkeypatch):
    monkeypatch.setattr(lc, "_final_eval", fake_final_eval)
    out = tmp_path / "out"
    dead = f"http://127.0.0.1:{free_port()}/v1"
    common = {"proposer": "openai", "model": "fake-model", "temperature": 1.0, "smoke": False,
              "max_attempts": 1, "prices": PRICES}
    with FakeChatServer(responder=responder, model="fake-model") as srv:
        runs = [{"label": "fake-llm", "size": "tiny", "base_url": srv.base_url, **common},
                {"label": "dead-server", "size": "70B", "base_url": dead, **common},
                {"label": "replayed", "size": "tiny", "base_url": dead, **common,
                 "transcript": str(out / "runs" / "fake-llm")},
                {"label": "GPT-4o", "size": "Closed", "proposer": "openai", "model": "gpt-4o",
                 "base_url": None}]
        res = lc.run(_params(dataset, tmp_path, runs), out)
        n_requests = len(srv.requests)
    assert n_requests > 0
    t = pd.read_csv(out / "llm_comparison.csv")
    assert list(t.columns) == list(rl.COLUMNS)
    by = t.set_index("label")
    assert list(t["label"]) == ["fake-llm", "dead-server", "replayed", "GPT-4o", "CrowdNav++"]
    # reachable: ran, its tokens are the ledger's, priced
    live = by.loc["fake-llm"]
    assert live["status"] == "ok" and live["tokens_kind"] == "fresh"
    ledger = [json.loads(x) for x in (out / "runs/fake-llm/stage1/llm/usage.jsonl").read_text().splitlines()]
    assert live["tokens"] == sum(r["prompt_tokens"] + r["completion_tokens"] for r in ledger) > 0
    assert live["llm_calls"] == len(ledger)
    assert live["cost_usd"] == pytest.approx(sum(r["prompt_tokens"] * 1e-6 + r["completion_tokens"] * 2e-6
                                                 for r in ledger))
    assert "usage.jsonl" in live["tokens_source"] and "tidy.csv" in live["sr_source"]
    # unreachable: not run, with the reason; the other rows are there
    d = by.loc["dead-server"]
    assert d["status"] == "not run" and "not reachable" in d["reason"] and np.isnan(d["SR"])
    assert not (out / "runs" / "dead-server").exists()
    assert by.loc["GPT-4o"]["status"] == "not run" and "no server configured" in by.loc["GPT-4o"]["reason"]
    assert by.loc["GPT-4o"]["paper_SR"] == pytest.approx(90.8)
    # replayed: no server, the same search and winner, tokens from the recording
    rp = by.loc["replayed"]
    assert rp["status"] == "ok" and rp["tokens_kind"] == "recorded (replayed)"
    assert rp["tokens"] == live["tokens"] and rp["SR"] == pytest.approx(live["SR"])
    assert (out / "runs/replayed/winner/reward.py").read_text() == \
        (out / "runs/fake-llm/winner/reward.py").read_text()
    # SR traces to the final evaluation's tidy rows (percent, at table_main.human_num)
    tidy = pd.read_csv(out / "runs/fake-llm/final/tidy.csv")
    sr = tidy[tidy["H"] == 20]["SR"]
    assert live["H"] == 20 and live["SR"] == pytest.approx(100 * sr.mean())
    assert live["SR_std"] == pytest.approx(100 * sr.std())
    assert by.loc["CrowdNav++"]["paper_SR"] == pytest.approx(84.3)
    for k in ("csv", "md", "tex", "figure", "metrics"):
        assert (out / res["files"][k].split("/")[-1]).is_file()
    assert (out / "llm_comparison.pdf").is_file() and (out / "run.json").is_file()
    m = json.loads((out / "metrics.json").read_text())
    assert m["fake-llm.SR"] == pytest.approx(live["SR"], abs=1e-3)
    assert set(m["not_run"]) == {"dead-server", "GPT-4o"}


def test_changed_tidy_changes_the_row(dataset, tmp_path, monkeypatch):
    """Traceability: the row's SR is the tidy table's (a different tidy gives a different SR)."""
    shift = {"v": 0.0}

    def shifted(cfg, methods, settings, outdir, log):
        t = fake_final_eval(cfg, methods, settings, outdir, log)
        t["SR"] = t["SR"] + shift["v"]
        t.to_csv(outdir / "tidy.csv", index=False)
        return t

    monkeypatch.setattr(lc, "_final_eval", shifted)
    runs = [{"label": "offline-expert", "proposer": "offline", "offline_library": "expert"}]
    p = _params(dataset, tmp_path, runs)
    a = pd.read_csv(tmp_path / "a" / "llm_comparison.csv") if lc.run(p, tmp_path / "a") else None
    shift["v"] = 0.1
    b = pd.read_csv(tmp_path / "b" / "llm_comparison.csv") if lc.run(p, tmp_path / "b") else None
    assert b.loc[0, "SR"] == pytest.approx(a.loc[0, "SR"] + 10.0)
    assert a.loc[0, "tokens"] == 0 and a.loc[0, "cost_usd"] == 0.0  # the offline proposer
    assert a.loc[0, "model"].startswith("offline GP (expert")


def test_config_errors():
    with pytest.raises(ValueError, match="labels must be unique"):
        lc.config_from_params({"llm_comparison": {"runs": [{"label": "a"}, {"label": "a"}]}})
    with pytest.raises(ValueError, match="label"):
        lc.config_from_params({"llm_comparison": {"runs": [{"label": "a b/c"}]}})
    with pytest.raises(ValueError, match="stages"):
        lc.config_from_params({"llm_comparison": {"stages": 4, "runs": []}})
    for name in ("smoke", "laptop", "workstation", "paper"):
        cc = lc.config_from_params(load_preset(name))
        assert cc.runs, name
    p = load_preset("paper")
    paper = lc.config_from_params(p)
    assert {r.label for r in paper.runs} >= {"GPT-OSS-120B", "Llama-3.1-70B"}
    # the paper's own model runs on the preset's server; the others wait for a base_url
    by = {r.label: r for r in paper.runs}
    assert by["GPT-OSS-120B"].llm.get("base_url") == p["llm"]["base_url"]
    assert by["GPT-OSS-120B"].llm.get("model") == p["llm"]["model"] == "openai/gpt-oss-120b"
    assert all(r.llm.get("base_url") is None for r in paper.runs
               if r.proposer == "openai" and r.label != "GPT-OSS-120B")


@pytest.mark.slow  # ~1 min on a busy 2-core machine: real trainings
def test_real_protocol_on_a_tiny_budget(dataset, tmp_path):
    """No seam: the winner and CrowdNav++ really train (32 env-steps) and are evaluated."""
    runs = [{"label": "offline-neutral", "proposer": "offline", "offline_library": "neutral"}]
    p = _params(dataset, tmp_path, runs)
    p["final_eval"] = dict(p["final_eval"], train_seeds=[1000], train_steps=32, human_nums=[5],
                           episodes=1, algo={"preset": "ppo_laptop", "num_envs": 2, "n_steps": 16,
                                             "n_minibatches": 2, "n_epochs": 1})
    p["sim"] = {"human_num": 5, "max_human_num": 5}
    p["stage3"] = dict(p["stage3"], human_num=5)
    lc.run(p, tmp_path / "out")
    t = pd.read_csv(tmp_path / "out" / "llm_comparison.csv").set_index("label")
    assert (t["status"] == "ok").all() and (t["H"] == 5).all()  # H falls back to the largest evaluated
    tidy = pd.read_csv(tmp_path / "out/runs/offline-neutral/final/tidy.csv")
    assert tidy["ok"].all() and re.search(r"winner/reward\.py", tidy["reward"].iloc[0])
    assert t.loc["offline-neutral", "SR"] == pytest.approx(100 * tidy["SR"].mean())


def test_a_failing_row_does_not_stop_the_others(dataset, tmp_path, monkeypatch):
    """A search that raises and a final evaluation that raises are rows with the reason."""
    calls = {"n": 0}

    def flaky(cfg, methods, settings, outdir, log):
        calls["n"] += 1
        if methods[0].key == "lc_breaks":
            raise RuntimeError("workers died")
        return fake_final_eval(cfg, methods, settings, outdir, log)

    monkeypatch.setattr(lc, "_final_eval", flaky)
    runs = [{"label": "breaks", "proposer": "offline"},
            {"label": "no-data", "proposer": "offline", "offline_library": "neutral"}]
    p = _params(dataset, tmp_path, runs)
    real_search_params = lc.search_params

    def search_params(params, run, rundir, k):
        q = real_search_params(params, run, rundir, k)
        if run.label == "no-data":
            q["stage1"] = dict(q["stage1"], dataset=str(tmp_path / "nowhere"))
        return q

    monkeypatch.setattr(lc, "search_params", search_params)
    lc.run(p, tmp_path / "out")
    t = pd.read_csv(tmp_path / "out" / "llm_comparison.csv").set_index("label")
    assert t.loc["breaks", "status"] == "failed" and "workers died" in t.loc["breaks", "reason"]
    assert t.loc["no-data", "status"] == "failed" and "search failed" in t.loc["no-data", "reason"]
    assert t.loc["CrowdNav++", "status"] == "ok" and calls["n"] == 2
