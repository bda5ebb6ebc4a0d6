"""The search budget in the cost table (evonav.report.cost_budget): the budget, each method's
schedule and its recorded spend, the budget mode as a label, and the EvoNav-vs-CARD savings under
both readings of the budget, each labelled."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from evonav.params import load_preset
from evonav.report import cost as rc
from evonav.report import cost_render as cr
from evonav.search import budget as B
from evonav.stages import cost as stage
from tests.test_report_cost import S, _val, root  # noqa: F401  (fixture)


def _params(budget: int = 3000) -> dict:
    """Schedules on the fixture's scale: EvoNav Stage II 2 x 1 x 100 + Stage III 1 x 1 x 1000."""
    p = load_preset("smoke")
    p["stage2"].update(population=2, rounds=1, train_steps=100, train_seeds=[0],
                       algo={"preset": "a2c_proxy", "num_envs": 4, "n_steps": 25})  # rollout 100
    p["stage3"].update(population=1, rounds=1, train_steps=1000, train_seeds=[0],
                       algo={"preset": "ppo_laptop", "num_envs": 8, "n_steps": 125})  # rollout 1000
    p["search"] = {"budget": "equal", "budget_env_steps": budget}
    return p


def _record(root: Path, params: dict) -> None:  # noqa: F811
    """Write each search's metrics.json budget block as the stages do."""
    sch = B.schedules(params)
    for folder, key in (("stage2", "EvoNav"), ("stage3", "EvoNav"), ("eureka", "Eureka"),
                        ("card", "CARD"), ("card_trainall", "CARD")):
        (root / "out" / folder / S / "metrics.json").write_text(
            json.dumps({"budget": sch[key].to_dict()}))


def test_budget_rows_show_the_budget_schedule_and_spend(root):  # noqa: F811
    p = _params(1200)  # = EvoNav's schedule: 2 x 100 + 1000
    _record(root, p)
    long = rc.build_long(root, [S], rc.Prices(), params=p)
    assert list(long.columns) == list(rc.LONG_COLUMNS)
    for method in ("EvoNav", "Eureka", "CARD", "CARD (train anyway)"):
        r = _val(long, method, "budget", "budget_env_steps")
        assert r["value"] == 1200 and "metrics.json" in r["source"]
        assert r["budget"] == "equal budget (1,200 env-steps)"
    assert _val(long, "Eureka", "budget", "scheduled_trainings")["value"] == 1
    assert _val(long, "EvoNav", "budget", "scheduled_env_steps")["value"] == 1200
    # spend = the recorded costs.csv trainings (fixture: EvoNav 100 + 100 + 1000, Eureka 4 x 1000)
    assert _val(long, "EvoNav", "budget", "spent_env_steps")["value"] == 1200
    assert _val(long, "EvoNav", "budget", "spent_cpu_h")["value"] == pytest.approx(432 / 3600)
    assert _val(long, "Eureka", "budget", "spent_trainings")["value"] == 4
    assert _val(long, "Eureka", "budget", "spent_fraction")["value"] == pytest.approx(100 * 4000 / 1200)
    assert _val(long, "CARD", "budget", "spent_cpu_h")["value"] == pytest.approx(2.0)
    # every search row carries the mode it ran under; final rows none
    assert set(long[(long["method"] == "CARD") & (long["part"] == "search")]["budget"]) == \
        {"equal budget (1,200 env-steps)"}
    assert set(long[long["part"] == "final evaluation"]["budget"]) == {""}
    # the measured savings are labelled with it
    sv = _val(long, "EvoNav vs CARD", "savings", "cpu_savings")
    assert sv["budget"] == "measured, equal budget (1,200 env-steps)"


def test_a_published_run_is_labelled_published(root):  # noqa: F811
    p = _params()
    p["search"]["budget"] = "published"
    _record(root, p)
    long = rc.build_long(root, [S], rc.Prices(), params=p)
    r = _val(long, "CARD", "budget", "scheduled_trainings")
    assert r["value"] == p["card"]["iterations"] and r["budget"].startswith("published protocols")
    assert _val(long, "EvoNav vs CARD", "savings", "cpu_savings")["budget"].startswith(
        "measured, published protocols")


def test_savings_under_both_readings_each_labelled(root):  # noqa: F811
    p = _params(1200)
    _record(root, p)
    long = rc.build_long(root, [S], rc.Prices(), params=p)
    eq = _val(long, "EvoNav vs CARD", "savings, equal budget (schedule)", "env_steps_savings")
    pub = _val(long, "EvoNav vs CARD", "savings, published protocols (schedule)", "env_steps_savings")
    # equal: EvoNav 1,200 vs CARD 1 x 1,000; published: CARD smoke's 2 iterations x 1,000
    assert eq["value"] == pytest.approx(100 * (1 - 1200 / 1000)) and "equal budget" in eq["source"]
    assert pub["value"] == pytest.approx(100 * (1 - 1200 / 2000)) and "published" in pub["source"]
    est = _val(long, "EvoNav vs CARD", "savings, published protocols (schedule)", "cpu_savings_est")
    # rates: Stage II 72 s / 200 steps, Stage III 360 s / 1000, CARD 7200 s / 2000; Stage I 360 s
    e_cpu = (360 + 200 * 72 / 200 + 1000 * 360 / 1000) / 3600
    c_cpu = 2000 * (7200 / 2000) / 3600
    assert est["value"] == pytest.approx(100 * (1 - e_cpu / c_cpu)) and "estimate" in est["source"]
    md = cr.to_markdown(long, rc.Prices(), "smoke")
    assert "## Search budget" in md and "equal budget (1,200 env-steps)" in md
    assert "savings, equal budget (schedule)" in md and "savings, published protocols (schedule)" in md


def test_unrecorded_runs_take_the_params_schedule_labelled(root):  # noqa: F811
    p = _params(1200)
    long = rc.build_long(root, [S], rc.Prices(), params=p)
    r = _val(long, "Eureka", "budget", "scheduled_env_steps")
    assert r["status"] == "ok" and "params (the run recorded no budget)" in r["source"]
    # no params, no record: missing with the reason, never zero
    bare = rc.build_long(root, [S], rc.Prices())
    r = _val(bare, "Eureka", "budget", "budget_env_steps")
    assert r["status"] == "missing" and "no recorded budget" in r["source"]
    s = _val(bare, "EvoNav vs CARD", "savings, equal budget (schedule)", "env_steps_savings")
    assert s["status"] == "missing"


def test_stage_shows_budget_and_spend(root, tmp_path):  # noqa: F811
    p = _params(1200)
    _record(root, p)
    res = stage.run(p, tmp_path / "cost_out", root=root)
    md = Path(res["files"]["md"]).read_text()
    assert "## Search budget" in md and "spent env-steps" in md and "1,200" in md
    m = json.loads(Path(res["files"]["metrics"]).read_text())
    assert m[f"{S}.Eureka.budget.budget_env_steps"] == 1200
    assert m[f"{S}.EvoNav.budget.spent_fraction"] == pytest.approx(100.0)
    assert f"{S}.EvoNav_vs_CARD.schedule_published.env_steps_savings" in m
