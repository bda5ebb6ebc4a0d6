"""The cost table (evonav.report.cost, stage ``cost``) on hand-built accounting files: schema,
every number traced to its file (change a costs.csv / tidy.csv number and the cell follows),
missing inputs shown as missing, the paper's prices and savings."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pandas as pd
import pytest

from evonav.report import cost as rc
from evonav.stages import cost as stage

S = "random"


def _usage(folder: Path, calls: list[tuple[int, int]]) -> None:
    (folder / "llm").mkdir(parents=True, exist_ok=True)
    with open(folder / "llm" / "usage.jsonl", "w") as f:
        for p, c in calls:
            f.write(json.dumps({"backend": "openai", "model": "m", "tags": {"stage": "x"},
                                "samples": 1, "prompt_tokens": p, "completion_tokens": c,
                                "retries": 0, "failures": 0, "latency_s": 0.1, "ok": True,
                                "replayed": False, "cost_usd": None, "t": 0.0}) + "\n")


def _run_json(folder: Path, cpu: float, children: float) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "run.json").write_text(json.dumps({"cpu_s": cpu, "cpu_children_s": children}))


def _costs(folder: Path, rows: list[tuple[int, float, float]]) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    pd.DataFrame([{"stage": "s", "round": 0, "candidate": f"c{i}", "seed": 0, "env_steps": e,
                   "wall_s": cpu, "cpu_s": cpu, "gpu_s": gpu, "device": "cuda" if gpu else "cpu",
                   "ok": True} for i, (e, cpu, gpu) in enumerate(rows)]).to_csv(folder / "costs.csv", index=False)


def _calls(folder: Path, calls: list[tuple[int, int]]) -> None:
    pd.DataFrame([{"stage": "card", "model": "m", "samples": 1, "prompt_tokens": p,
                   "completion_tokens": c, "replayed": False, "latency_s": 0.0, "cost_usd": None}
                  for p, c in calls]).to_csv(folder / "llm_calls.csv", index=False)


def _tidy(folder: Path, method: str, runs: list[tuple[str, int, float, float]]) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    rows = [{"method": method, "label": method, "setting": S, "H": h, "train_seed": i, "ok": True,
             "SR": 0.5, "run_key": k, "env_steps": e, "train_cpu_s": cpu, "train_gpu_s": gpu}
            for i, (k, e, cpu, gpu) in enumerate(runs) for h in (5, 20)]
    pd.DataFrame(rows).to_csv(folder / "tidy.csv", index=False)


@pytest.fixture
def root(tmp_path):
    o = tmp_path / "out"
    _run_json(o / "stage1" / S, 30.0, 330.0)
    _usage(o / "stage1" / S, [(1000, 500), (2000, 500)])
    for st, rows in (("stage2", [(100, 36.0, 0.0), (100, 36.0, 0.0)]), ("stage3", [(1000, 360.0, 0.0)])):
        _costs(o / st / S, rows)
        _usage(o / st / S, [(3000, 1000)])
        _run_json(o / st / S, 10.0, 400.0)
    _tidy(o / "final_evonav" / S, "evonav", [("k1", 500, 180.0, 0.0), ("k2", 500, 180.0, 0.0)])
    _tidy(o / "baselines_learned", "crowdnav", [("k3", 500, 180.0, 0.0)])
    for st, rows in (("card", [(1000, 3600.0, 7200.0)] * 2), ("card_trainall", [(1000, 3600.0, 7200.0)] * 3),
                     ("eureka", [(1000, 720.0, 0.0)] * 4)):
        _costs(o / st / S, rows)
        _calls(o / st / S, [(10000, 2000)])
        _run_json(o / st / S, 5.0, 5.0)
    return tmp_path


def _val(long, method, part, q, setting=S):
    r = long[(long["setting"] == setting) & (long["method"] == method) & (long["part"] == part)
             & (long["quantity"] == q)]
    assert len(r) == 1, (method, part, q)
    return r.iloc[0]


def test_schema_and_every_number_names_its_file(root):
    long = rc.build_long(root, [S], rc.Prices())
    assert list(long.columns) == list(rc.LONG_COLUMNS)
    ok = long[long["status"] == "ok"]
    assert ok["value"].notna().all() and (ok["source"].str.len() > 0).all()
    counted = ok[ok["quantity"].isin(["trainings", "env_steps", "cpu_h", "gpu_h", "tokens"])
                 & (ok["part"] != "savings")]
    assert counted["source"].str.contains(r"costs\.csv|tidy\.csv|run\.json|usage\.jsonl|llm_calls\.csv|trains no").all()
    methods = set(long["method"])
    assert {"EvoNav", "Eureka", "CARD", "CARD (train anyway)", "CrowdNav++"} <= methods
    assert set(long[long["method"] == "EvoNav"]["part"]) == {"Stage I", "Stage II", "Stage III",
                                                              "search", "final evaluation", "budget"}


def test_numbers_are_the_recorded_ones(root):
    long = rc.build_long(root, [S], rc.Prices())
    assert _val(long, "EvoNav", "Stage I", "cpu_h")["value"] == pytest.approx(360 / 3600)
    assert _val(long, "EvoNav", "Stage I", "tokens")["value"] == 4000
    assert _val(long, "EvoNav", "Stage II", "trainings")["value"] == 2
    assert _val(long, "EvoNav", "search", "env_steps")["value"] == 1200
    assert _val(long, "EvoNav", "search", "cpu_h")["value"] == pytest.approx((360 + 72 + 360) / 3600)
    assert _val(long, "EvoNav", "search", "tokens")["value"] == 4000 + 2 * 4000
    assert _val(long, "EvoNav", "final evaluation", "trainings")["value"] == 2  # per run_key, not per H
    assert _val(long, "CrowdNav++", "final evaluation", "cpu_h")["value"] == pytest.approx(0.05)
    assert _val(long, "CARD", "search", "gpu_h")["value"] == pytest.approx(4.0)
    assert _val(long, "CARD (train anyway)", "search", "trainings")["value"] == 3
    # money at the paper's prices: $0.50 per GPU-hour, $0.2917 per 1M tokens
    assert _val(long, "CARD", "search", "gpu_usd")["value"] == pytest.approx(2.0)
    assert _val(long, "CARD", "search", "llm_usd")["value"] == pytest.approx(12000 * 0.2917e-6)
    assert _val(long, "CARD", "search", "total_usd")["value"] == pytest.approx(2.0 + 12000 * 0.2917e-6)
    # savings: EvoNav has no GPU time here, CARD has 4 h
    assert _val(long, "EvoNav vs CARD", "savings", "gpu_savings")["value"] == pytest.approx(100.0)
    cpu = 100 * (1 - (360 + 72 + 360) / 7200)
    assert _val(long, "EvoNav vs CARD", "savings", "cpu_savings")["value"] == pytest.approx(cpu)
    assert _val(long, "EvoNav vs CARD (train anyway)", "savings", "cpu_savings")["value"] == \
        pytest.approx(100 * (1 - 792 / 10800))


def test_a_changed_record_changes_its_cell(root):
    before = rc.build_long(root, [S], rc.Prices())
    c = pd.read_csv(root / "out/card/random/costs.csv")
    c.loc[0, "cpu_s"] += 3600.0
    c.to_csv(root / "out/card/random/costs.csv", index=False)
    t = pd.read_csv(root / "out/final_evonav/random/tidy.csv")
    t.loc[t["run_key"] == "k1", "train_gpu_s"] = 1800.0
    t.to_csv(root / "out/final_evonav/random/tidy.csv", index=False)
    after = rc.build_long(root, [S], rc.Prices())
    assert _val(after, "CARD", "search", "cpu_h")["value"] == \
        pytest.approx(_val(before, "CARD", "search", "cpu_h")["value"] + 1.0)
    assert _val(after, "EvoNav vs CARD", "savings", "cpu_savings")["value"] > \
        _val(before, "EvoNav vs CARD", "savings", "cpu_savings")["value"]
    assert _val(after, "EvoNav", "final evaluation", "gpu_h")["value"] == pytest.approx(0.5)
    assert _val(after, "EvoNav", "final evaluation", "gpu_usd")["value"] == pytest.approx(0.25)


def test_missing_inputs_show_as_missing_not_zero(root):
    import shutil

    shutil.rmtree(root / "out/stage3")
    shutil.rmtree(root / "out/card_trainall")
    long = rc.build_long(root, [S], rc.Prices())
    for method, part in (("EvoNav", "Stage III"), ("EvoNav", "search"), ("CARD (train anyway)", "search")):
        r = _val(long, method, part, "cpu_h")
        assert r["status"] == "missing" and math.isnan(r["value"]) and r["source"]
    r = _val(long, "EvoNav vs CARD", "savings", "total_savings")
    assert r["status"] == "missing" and "missing" in r["source"]
    assert _val(long, "Eureka", "search", "cpu_h")["status"] == "ok"


def test_zero_gpu_card_gives_no_gpu_saving_but_a_cpu_one(root):
    for st in ("card", "card_trainall"):
        c = pd.read_csv(root / f"out/{st}/random/costs.csv")
        c["gpu_s"] = 0.0
        c.to_csv(root / f"out/{st}/random/costs.csv", index=False)
    long = rc.build_long(root, [S], rc.Prices())
    g = _val(long, "EvoNav vs CARD", "savings", "gpu_savings")
    assert g["status"] == "missing" and "is 0" in g["source"]
    assert _val(long, "EvoNav vs CARD", "savings", "total_cpu_priced_savings")["status"] == "ok"


def test_paper_values_and_prices():
    paper = rc.load_paper_values()
    v = {(r["method"], r["quantity"]): r["paper"] for _, r in paper.iterrows()}
    assert v[("CARD", "gpu_usd")] / v[("CARD", "gpu_h")] == pytest.approx(rc.PAPER_PRICES["gpu_per_hour"])
    assert v[("EvoNav", "gpu_usd")] / v[("EvoNav", "gpu_h")] == pytest.approx(rc.PAPER_PRICES["gpu_per_hour"])
    assert v[("EvoNav", "llm_usd")] / v[("EvoNav", "tokens")] * 1e6 == pytest.approx(rc.PAPER_PRICES["prompt_per_1m"], rel=1e-3)
    assert round(v[("CARD", "tokens")] * rc.PAPER_PRICES["prompt_per_1m"] / 1e6, 2) == v[("CARD", "llm_usd")]
    assert v[("EvoNav vs CARD", "gpu_savings")] == 74
    with pytest.raises(ValueError, match="unknown keys"):
        rc.Prices.from_params({"gpu_per_hr": 1.0})


def test_stage_writes_its_artifacts(root, tmp_path):
    params = {"preset": "smoke", "settings": [S], "cost": {"prices": {"gpu_per_hour": 1.0}}}
    res = stage.run(params, tmp_path / "cost_out", root=root)
    for k in ("csv", "md", "tex", "figure", "metrics"):
        assert Path(res["files"][k]).is_file(), k
    assert (tmp_path / "cost_out" / "cost.pdf").is_file() and (tmp_path / "cost_out" / "run.json").is_file()
    m = json.loads((tmp_path / "cost_out" / "metrics.json").read_text())
    assert m["random.CARD.total_usd"] == pytest.approx(4.0 + 12000 * 0.2917e-6)
    assert m["random.EvoNav_vs_CARD.gpu_savings"] == pytest.approx(100.0)
    md = (tmp_path / "cost_out" / "cost.md").read_text()
    assert "paper 36" in md and "Savings" in md


@pytest.mark.parametrize("name", ["smoke", "laptop", "workstation", "paper"])
def test_every_preset_prices_like_the_paper(name):
    from evonav.params import load_preset

    p = load_preset(name)
    prices = rc.Prices.from_params(p["cost"]["prices"])
    assert prices.gpu_per_hour == pytest.approx(18.00 / 36) == pytest.approx(4.60 / 9.2)
    assert prices.prompt_per_1m == pytest.approx(0.21 / 0.72, rel=1e-3)
    assert rc.Prices() == prices
