"""Stage ``replication`` (search-level replication) and its table (:mod:`evonav.report.replication`):
what a search seed changes, refusals at the door, rows for failed searches, the spread table."""

from __future__ import annotations

import json
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from evonav.params import load_preset
from evonav.report import replication as rr
from evonav.rl.protocol import METRICS
from evonav.stages import replication as rep
from evonav.stages import replication_table
from evonav.stages._errors import NoValidRewardError


def _params(tmp_path: Path, method_seeds=(1, 2, 3)) -> dict:
    p = load_preset("smoke")
    p["final_eval"] = dict(p["final_eval"], cache_dir=str(tmp_path / "cache"))
    p["replication"] = dict(p["replication"], search_seeds=list(method_seeds))
    return p


class FakeStage:
    """A search stage that writes a winner whose code depends on the seed it was given (or refuses
    for the seeds in ``refuse``); records the params of every call."""

    def __init__(self, name: str, last: bool, refuse=()):
        self.name, self.last, self.refuse, self.calls = name, last, set(refuse), []

    def run(self, params, outdir, setting=None):
        self.calls.append((params["seed"], dict(params["stage3"]), str(outdir), setting))
        if params["seed"] in self.refuse:
            raise NoValidRewardError(f"seed {params['seed']}: nothing valid")
        outdir = Path(outdir)
        outdir.mkdir(parents=True, exist_ok=True)
        (outdir / "metrics.json").write_text(json.dumps({"env_steps": 100, "train_cpu_s": 2.5}))
        if self.last:
            (outdir / "best").mkdir(exist_ok=True)
            (outdir / "best" / "reward.py").write_text(
                f"def compute_reward(inst, traj):\n    return {params['seed']}.0\n")
            (outdir / "best" / "meta.json").write_text(json.dumps({"id": f"w{params['seed']}"}))


def fake_final_eval(calls):
    def final(pcfg, methods, setting, outdir, log):
        calls.append((tuple(pcfg.train_seeds), [m.key for m in methods]))
        rows = []
        for i, m in enumerate(methods):
            for h in pcfg.human_nums:
                rows.append({"method": m.key, "label": m.label, "setting": setting, "H": h,
                             "train_seed": pcfg.train_seeds[0], "ok": True,
                             **{k: 0.1 for k in METRICS}, "SR": 0.5 + 0.1 * i, "CR": 0.3 - 0.05 * i,
                             "episodes": pcfg.episodes, "run_key": f"k{i}",
                             "run_folder": str(outdir / m.key)})
        tidy = pd.DataFrame(rows)
        Path(outdir).mkdir(parents=True, exist_ok=True)
        tidy.to_csv(Path(outdir) / "tidy.csv", index=False)
        return tidy
    return final


def _install(monkeypatch, method: str, refuse=()):
    stages = {n: FakeStage(n, i == len(rep.METHOD_STAGES[method]) - 1, refuse)
              for i, n in enumerate(rep.METHOD_STAGES[method])}
    monkeypatch.setattr(rep, "_stage_module", lambda name: stages[name])
    # concurrent searches (CARD's default) run in threads here, so the fake stages see them
    monkeypatch.setattr(rep, "_executor", lambda n: ThreadPoolExecutor(max_workers=n))
    calls: list = []
    monkeypatch.setattr(rep, "_final_eval", fake_final_eval(calls))
    return stages, calls


def test_search_params_shift_the_seed_and_training_seeds(tmp_path):
    p = _params(tmp_path)
    p["stage2"] = dict(p["stage2"], train_seeds=[0, 1])
    cfg = rep.config_from_params(p, "evonav")
    q = rep.search_params(p, cfg, 2, tmp_path / "r")
    assert q["seed"] == 2
    assert q["stage2"]["train_seeds"] == [200, 201] and q["stage3"]["train_seeds"] == [200]
    assert q["stage2"]["input"] == str(tmp_path / "r" / "stage1" / "population.json")
    assert q["stage3"]["input"] == str(tmp_path / "r" / "stage2" / "population.json")
    assert q["sim"]["setting"] == cfg.setting == "random"
    assert p["seed"] == 0 and p["stage3"]["train_seeds"] == [0]  # the caller's params untouched
    # seed 0 with stride 0 is the main search
    p0 = dict(p, replication=dict(p["replication"], seed_stride=0))
    q0 = rep.search_params(p0, rep.config_from_params(p0, "evonav"), 0, tmp_path / "r")
    assert q0["stage3"]["train_seeds"] == p["stage3"]["train_seeds"] and q0["seed"] == 0


def test_config_refusals(tmp_path):
    p = _params(tmp_path)
    with pytest.raises(ValueError, match="not in replication.methods"):
        rep.config_from_params(dict(p, replication=dict(p["replication"], methods=["card"])),
                               "eureka")
    with pytest.raises(ValueError, match="method must be one of"):
        rep.config_from_params(dict(p, replication=dict(p["replication"], methods=["dsrnn"])),
                               "dsrnn")
    with pytest.raises(ValueError, match="distinct"):
        rep.config_from_params(dict(p, replication=dict(p["replication"], search_seeds=[1, 1])),
                               "card")
    with pytest.raises(ValueError, match="human_num 15"):
        rep.config_from_params(dict(p, replication=dict(p["replication"], human_num=15)), "card")
    for name in ("smoke", "laptop", "workstation", "paper"):
        q = load_preset(name)
        for m in q["replication"]["methods"]:
            c = rep.config_from_params(q, m)
            assert c.train_seed == q["final_eval"]["train_seeds"][0]
            if name != "smoke":
                assert len(c.search_seeds) >= 3 and c.setting == "no_random" and 0 not in c.search_seeds


def test_a_training_seed_clash_refuses_before_any_search(tmp_path, monkeypatch):
    p = _params(tmp_path, method_seeds=(2,))
    p["replication"] = dict(p["replication"], seed_stride=500)  # stage3 seed 0 + 500 x 2 = 1000
    stages, calls = _install(monkeypatch, "eureka")
    with pytest.raises(ValueError, match=r"\[1000\] were used in the search"):
        rep.run(p, tmp_path / "out", method="eureka")
    assert not stages["eureka"].calls and not calls


@pytest.mark.parametrize("method", ["evonav", "eureka", "card"])
def test_every_seed_searched_and_retrained_once(tmp_path, monkeypatch, method):
    p = _params(tmp_path)
    stages, calls = _install(monkeypatch, method)
    out = rep.run(p, tmp_path / "out", method=method)
    for st in stages.values():  # each stage ran once per search seed, in the seed's own folder
        done = sorted(st.calls, key=lambda c: c[0])  # CARD's searches run side by side
        assert [c[0] for c in done] == [1, 2, 3]
        assert [c[2] for c in done] == [str(tmp_path / "out" / "runs" / f"seed{s}" / st.name)
                                        for s in (1, 2, 3)]
    assert calls == [((p["final_eval"]["train_seeds"][0],),
                      [rep.method_key(method, s) for s in (1, 2, 3)])]  # one protocol call
    t = pd.read_csv(out["table"])
    assert list(t["search_seed"]) == [1, 2, 3] and (t["status"] == "ok").all()
    assert list(t["SR"]) == pytest.approx([0.5, 0.6, 0.7]) and (t["H"] == 20).all()
    steps = 100 * len(rep.METHOD_STAGES[method])
    assert (t["search_env_steps"] == steps).all()
    assert len(set(t["winner_digest"])) == 3 and list(t["winner_id"]) == ["w1", "w2", "w3"]
    assert out["metrics"]["SR"] == pytest.approx(0.6)
    assert out["metrics"]["SR_std"] == pytest.approx(0.1)


def test_a_search_without_a_valid_reward_is_a_row_then_a_refusal(tmp_path, monkeypatch):
    p = _params(tmp_path)
    stages, calls = _install(monkeypatch, "card", refuse={2})
    with pytest.raises(NoValidRewardError, match=r"1 of 3 search seed\(s\) found no valid reward: 2"):
        rep.run(p, tmp_path / "out", method="card")
    t = pd.read_csv(tmp_path / "out" / "replication.csv")
    assert list(t["status"]) == ["ok", rep.NO_VALID, "ok"]
    assert (tmp_path / "out" / "runs" / "seed2" / "refusal.txt").is_file()
    assert calls[0][1] == [rep.method_key("card", 1), rep.method_key("card", 3)]
    assert np.isnan(t.loc[1, "SR"]) and t.loc[2, "SR"] == pytest.approx(0.6)


def test_a_failed_search_is_a_row_and_the_stage_finishes(tmp_path, monkeypatch):
    p = _params(tmp_path, method_seeds=(1, 2))
    stages, calls = _install(monkeypatch, "eureka")
    real = stages["eureka"].run

    def flaky(params, outdir, setting=None):
        if params["seed"] == 1:
            raise RuntimeError("worker died\nmore")
        return real(params, outdir, setting)
    stages["eureka"].run = flaky
    out = rep.run(p, tmp_path / "out", method="eureka")
    t = pd.read_csv(out["table"])
    assert list(t["status"]) == ["failed", "ok"]
    assert t.loc[0, "reason"] == "search failed: RuntimeError: worker died"
    assert out["metrics"]["ok"] == 1 and out["metrics"]["SR_std"] is None


def test_card_searches_side_by_side_share_the_workers_and_match_serial(tmp_path, monkeypatch):
    p = _params(tmp_path)
    p["stage3"] = dict(p["stage3"], workers=2)
    assert rep.config_from_params(p, "card").concurrent == 2  # the default for CARD
    stages, calls = _install(monkeypatch, "card")
    out = rep.run(p, tmp_path / "side", method="card")
    assert {c[0] for c in stages["card"].calls} == {1, 2, 3}
    side = pd.read_csv(out["table"])
    stages, calls = _install(monkeypatch, "card")
    p1 = dict(p, replication=dict(p["replication"], concurrent_searches=1))
    serial = pd.read_csv(rep.run(p1, tmp_path / "serial", method="card")["table"])
    paths = ["run_folder", "winner"]  # the two runs' own folders
    pd.testing.assert_frame_equal(side.drop(columns=paths), serial.drop(columns=paths))
    # each concurrent search ran with its share of the workers; serial with all of them
    q = rep.search_params(p, rep.config_from_params(p, "card"), 1, tmp_path / "r")
    assert q["card"]["workers"] == 1 and q["stage3"]["workers"] == 1
    assert rep.search_params(p1, rep.config_from_params(p1, "card"), 1,
                             tmp_path / "r")["stage3"]["workers"] == 2
    assert json.loads((tmp_path / "side" / "run.json").read_text())["extra"][
        "concurrent_searches"] == 2


def test_a_dead_search_process_is_a_failed_row(tmp_path, monkeypatch):
    p = _params(tmp_path, method_seeds=(1, 2))
    stages, calls = _install(monkeypatch, "card")

    class Dying(ThreadPoolExecutor):
        def submit(self, fn, params, cfg, seed, rundir):
            if seed == 2:
                f: Future = Future()
                f.set_exception(RuntimeError("A process in the process pool was terminated"))
                return f
            return super().submit(fn, params, cfg, seed, rundir)
    monkeypatch.setattr(rep, "_executor", lambda n: Dying(max_workers=n))
    t = pd.read_csv(rep.run(p, tmp_path / "out", method="card")["table"])
    assert list(t["status"]) == ["ok", "failed"]
    assert t.loc[1, "reason"].startswith("search process failed: RuntimeError: A process")
    assert (tmp_path / "out" / "runs" / "seed1" / "search.log").is_file()


def test_concurrent_searches_run_in_spawned_processes(tmp_path):
    """The real pool: each search is a spawned process (its params and config pickle); the
    stage's dataset is missing, so every search fails at once and is a row with the reason."""
    p = _params(tmp_path, method_seeds=(1, 2))
    p["stage1"] = dict(p["stage1"], dataset=str(tmp_path / "no_such_dataset"))
    p["replication"] = dict(p["replication"], concurrent_searches=2)
    cfg = rep.config_from_params(p, "evonav")
    assert cfg.concurrent == 2
    rows = rep._run_searches(p, cfg, tmp_path / "out", lambda m: None)
    assert [r["search_seed"] for r in rows] == [1, 2]
    assert all(r["status"] == "failed" and r["reason"].startswith("search failed:") for r in rows)
    for s in (1, 2):
        assert "stage1" in (tmp_path / "out" / "runs" / f"seed{s}" / "search.log").read_text()


def _main_tidy(root: Path, method: str, values, setting="no_random", h=20):
    d = root / "out" / f"final_{method}" / setting
    d.mkdir(parents=True, exist_ok=True)
    pd.DataFrame([{"method": method, "setting": setting, "H": hh, "train_seed": 1000 + i, "ok": True,
                   "SR": v, "CR": 1 - v, "TR": 0.0}
                  for i, v in enumerate(values) for hh in (5, h)]).to_csv(d / "tidy.csv", index=False)


def test_table_spread_over_search_seeds_beside_training_seeds(tmp_path):
    rows = pd.DataFrame([{"method": "evonav", "search_seed": s, "status": "ok", "SR": v, "CR": 0.1,
                          "TR": 0.0} for s, v in ((1, 0.6), (2, 0.8), (3, 0.7))]
                        + [{"method": "card", "search_seed": 1, "status": "ok", "SR": 0.4, "CR": 0.5,
                            "TR": 0.1},
                           {"method": "card", "search_seed": 2, "status": rep.NO_VALID}])
    _main_tidy(tmp_path, "evonav", [0.70, 0.72, 0.74])
    _main_tidy(tmp_path, "card", [0.5, 0.5, 0.5])
    main = rr.main_rows(tmp_path, ["evonav", "card"], "no_random", 20)
    assert len(main) == 6 and (main["H"] == 20).all()
    t = rr.build_table(rows, main, ["evonav", "card"]).set_index(["method", "metric"])
    e = t.loc[("evonav", "SR")]
    assert e["search_mean"] == pytest.approx(0.7) and e["search_std"] == pytest.approx(0.1)
    assert e["train_std"] == pytest.approx(0.02) and e["std_ratio"] == pytest.approx(5.0)
    c = t.loc[("card", "SR")]
    assert c["search_n"] == 1 and np.isnan(c["search_std"]) and c["search_failed"] == 1
    assert np.isnan(c["std_ratio"])  # a spread of one value, and a training spread of 0
    md = rr.to_markdown(t.reset_index(), "no_random", 20, {"train_seed": 1000, "episodes": 500})
    assert "| EvoNav | SR | 70.0 ± 10.0 (n=3) | 60.0-80.0 | 72.0 ± 2.0 (n=3) | 5.00 | 0 of 3 |" in md
    assert "| CARD | SR | 40.0 ± n/a (n=1) | 40.0-40.0 | 50.0 (n=3, all equal) | n/a | 1 of 2 |" in md
    assert "± 0.0" not in md


def test_table_stage_end_to_end(tmp_path):
    p = load_preset("laptop")
    for m, vals in (("evonav", (0.6, 0.8, 0.7)), ("eureka", (0.5, 0.55, 0.6))):
        d = tmp_path / "out" / "replication" / m
        d.mkdir(parents=True)
        pd.DataFrame([{"method": m, "setting": "no_random", "search_seed": s, "status": "ok",
                       "SR": v, "CR": 0.2, "TR": 0.0} for s, v in zip((1, 2, 3), vals)]
                     ).to_csv(d / "replication.csv", index=False)
        _main_tidy(tmp_path, m, [0.7, 0.7, 0.76])
    out = replication_table.run(p, tmp_path / "table", root=tmp_path)
    assert out["metrics"]["evonav.search_mean"] == pytest.approx(0.7)
    assert out["metrics"]["card.search_mean"] is None  # no replication ran for CARD
    md = Path(out["files"]["md"]).read_text()
    assert "CARD | SR | n/a |" in md and Path(out["files"]["md"]).name == "replication_table.md" and Path(out["files"]["figure"]).stat().st_size > 1000
