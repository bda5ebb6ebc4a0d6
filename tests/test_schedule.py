"""evonav.search.schedule: ASHA over fixed candidates with Optuna's successive-halving pruner."""

from __future__ import annotations

import pytest

from evonav.search.schedule import Rung, ScheduleConfig, run_asha

LADDER = [Rung("cheap", 10), Rung("mid", 100), Rung("top", 1000)]


def scripted(values: dict[str, list[float | None]]):
    calls: list[tuple[str, int]] = []

    def measure(c: str, k: int):
        calls.append((c, k))
        return values[c][k]

    return measure, calls


def test_first_candidate_climbs_and_a_worse_one_stops_at_the_cheap_rung():
    m, calls = scripted({"a": [0.5, 0.5, 0.5], "b": [0.1, 0.9, 0.9], "c": [0.6, 0.7, 0.8]})
    r = run_asha(["a", "b", "c"], LADDER, m, ScheduleConfig(reduction_factor=2))
    # a: alone at each rung, so the best so far: promoted to the top (Optuna cannot pause it)
    assert [(x.candidate, x.rung, x.decision) for x in r.measurements] == [
        ("a", 0, "promoted"), ("a", 1, "promoted"), ("a", 2, "top"),
        ("b", 0, "stopped"),  # 0.1 < 0.5: not in the best half of {0.5, 0.1}
        ("c", 0, "promoted"), ("c", 1, "promoted"), ("c", 2, "top")]
    assert ("b", 1) not in calls  # a stopped candidate's dearer rungs are never trained
    assert len(calls) == len(set(calls))
    assert (r.pick, r.pick_rung, r.pick_value) == ("c", 2, 0.8)
    assert r.spent_env_steps == 10 * 3 + 100 * 2 + 1000 * 2
    assert not r.stopped_by_budget


def test_a_tie_with_the_best_is_promoted():
    m, _ = scripted({"a": [0.5, 0.0, 0.0], "b": [0.5, 0.1, 0.3]})
    r = run_asha(["a", "b"], LADDER, m, ScheduleConfig(reduction_factor=2))
    assert [x.decision for x in r.measurements if x.candidate == "b"] == ["promoted", "promoted",
                                                                          "top"]
    assert r.pick == "b"


def test_the_budget_caps_spending_and_no_measurement_beyond_it_starts():
    vals = {c: [1.0, 1.0, 1.0] for c in "abcd"}
    m, calls = scripted(vals)
    r = run_asha(list("abcd"), LADDER, m, ScheduleConfig(reduction_factor=2, budget_env_steps=2300))
    assert r.spent_env_steps <= 2300
    assert r.stopped_by_budget
    # a, b reach the top (2 x 1110 = 2220); c's cheap rung (10) fits, its mid rung (100) does not
    assert calls == [("a", 0), ("a", 1), ("a", 2), ("b", 0), ("b", 1), ("b", 2), ("c", 0)]
    assert r.pick_rung == 2 and r.pick == "a"  # ties at the top: the earlier candidate


def test_the_pick_comes_from_the_highest_rung_reached():
    # d is best at the cheap rung, but only a reached the top before the budget ran out
    m, _ = scripted({"a": [0.1, 0.1, 0.2], "d": [0.9, 0.9, 0.9]})
    r = run_asha(["a", "d"], LADDER, m, ScheduleConfig(reduction_factor=2, budget_env_steps=1200))
    assert (r.pick, r.pick_rung) == ("a", 2)
    assert r.reached(0) == ["a", "d"] and r.reached(2) == ["a"]


def test_a_failed_measurement_costs_its_steps_and_is_never_picked():
    m, calls = scripted({"a": [None, 1.0, 1.0], "b": [0.0, 0.0, 0.0]})
    r = run_asha(["a", "b"], LADDER, m, ScheduleConfig(reduction_factor=2))
    assert r.measurements[0].decision == "failed"
    assert ("a", 1) not in calls
    assert r.pick == "b" and r.spent_env_steps == 10 + 1110


def test_nothing_affordable_picks_nothing():
    m, calls = scripted({"a": [1.0, 1.0, 1.0]})
    r = run_asha(["a"], LADDER, m, ScheduleConfig(budget_env_steps=5))
    assert r.pick is None and r.spent_env_steps == 0 and calls == [] and r.stopped_by_budget


def test_eta_three_keeps_the_best_third():
    # after 3 candidates at the cheap rung, the 4th must be the best of 4 (4 // 3 = 1 kept)
    vals = {"a": [0.9, 0, 0], "b": [0.8, 0, 0], "c": [0.7, 0, 0], "d": [0.85, 0, 0]}
    m, _ = scripted(vals)
    r = run_asha(list("abcd"), LADDER, m, ScheduleConfig(reduction_factor=3))
    first = {x.candidate: x.decision for x in r.measurements if x.rung == 0}
    assert first == {"a": "promoted", "b": "stopped", "c": "stopped", "d": "stopped"}


@pytest.mark.parametrize("bad", [
    dict(rungs=[], cfg=ScheduleConfig()),
    dict(rungs=LADDER, cfg=ScheduleConfig(), cands=["a", "a"]),
])
def test_bad_input_is_a_clear_error(bad):
    with pytest.raises(ValueError):
        run_asha(bad.get("cands", ["a"]), bad["rungs"], lambda c, k: 0.0, bad["cfg"])


def test_bad_config_is_a_clear_error():
    with pytest.raises(ValueError, match="reduction_factor"):
        ScheduleConfig(reduction_factor=1)
    with pytest.raises(ValueError, match="env_steps"):
        Rung("x", -1)


def test_the_replay_benchmark_holds_every_method_to_fixed3s_budget():
    """benchmarks/multifidelity.py on the committed fidelity-sweep rows (full set only)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import multifidelity as mf

    table, score1, _ = mf.load("random")
    assert len(score1) == 16
    pool = sorted(score1.index, key=lambda r: (-score1[r], r))
    rows = mf.evaluate_pool(pool, table, n2=8, n3=2)
    for r in rows:
        if r["method"].startswith("asha") or r["method"] == "fixed3":
            assert 0 < r["env_steps"] <= r["budget"]
            assert r["pick"] in pool
        # judged by the other seed than the one that selected
        if r["pick"] is not None:
            other = table.loc[(r["pick"], "truth", 1 - r["select_seed"]), "q"]
            assert r["q"] == pytest.approx(float(other))
    # fixed3: 8 trainings at 500k and 2 at the truth recipe
    rp = mf.Replay(table, 0)
    _, spent = mf.fixed3(pool, rp, 8, 2)
    assert spent == sum(rp.cost("ppo_500k", x) for x in pool[:8]) + 2 * rp.cost("truth", pool[0])
