"""Data types and the deterministic multi-objective fallback ordering."""

import math

import pytest

from evonav.llm.base import (CandidateView, Feedback, OpContext, Proposal, fallback_order,
                             pareto_ranks)


def test_fallback_order_pareto_then_tiebreak():
    ids = ["a", "b", "c", "d"]
    m = [
        {"SR": 0.90, "CR": 0.05, "TR": 0.05, "ITR": 0.1},
        {"SR": 0.90, "CR": 0.05, "TR": 0.05, "ITR": 0.05},   # same main metrics, less intrusion
        {"SR": 0.80, "CR": 0.10, "TR": 0.10},                # dominated by a and b
        {"SR": 0.85, "CR": 0.01, "TR": 0.14},                # on the front (lowest CR)
    ]
    assert pareto_ranks(m) == [0, 0, 1, 0]
    assert fallback_order(ids, m) == ("b", "a", "d", "c")


def test_fallback_order_missing_and_nan_are_worst():
    ids = ["x", "y", "z"]
    m = [{"SR": math.nan}, {"SR": 0.1}, {}]
    assert fallback_order(ids, m)[0] == "y"


def test_fallback_order_stage1_scores_and_ties_by_id():
    assert fallback_order(["b", "a", "c"], [{"score": 0.2}, {"score": 0.2}, {"score": 0.9}]) \
        == ("c", "a", "b")


def test_fallback_order_rejects_bad_input():
    with pytest.raises(ValueError, match="2 ids but 1"):
        fallback_order(["a", "b"], [{}])
    with pytest.raises(ValueError, match="unique"):
        fallback_order(["a", "a"], [{}, {}])


def test_types_validate():
    with pytest.raises(ValueError, match="score"):
        Feedback()
    with pytest.raises(ValueError, match="unknown operation"):
        Proposal(source="", func_name="f", operation="magic")
    v = CandidateView(id="c", source="s", score=0.5, metrics={"SR": 0.9})
    assert v.performance_text() == "score=0.5000, SR=0.9"
    assert CandidateView(id="c", source="s", failure="boom").performance_text() == "failed: boom"
    ctx = OpContext(stage="stage2", generation=3, tags={"candidate": "c1"})
    assert ctx.accounting_tags("refine") == {"stage": "stage2", "generation": 3,
                                             "operation": "refine", "candidate": "c1"}
