"""evonav.search.concurrency: how many searches of a method run side by side, and their share
of the workers."""

from __future__ import annotations

import pytest

from evonav.params import load_preset
from evonav.search.concurrency import (auto_concurrency, concurrency, group_workers,
                                       split_workers)


def _p(**over):
    p = {"stage1": {"workers": 2}, "stage2": {"workers": 2}, "stage3": {"workers": 2,
                                                                         "train_seeds": [0]},
         "eureka": {}, "card": {}, "replication": {}}
    p.update(over)
    return p


def test_auto_fills_the_workers_only_for_card():
    assert auto_concurrency(_p(), "card", 3) == 2
    assert auto_concurrency(_p(), "card", 1) == 1  # never more searches than there are
    assert auto_concurrency(_p(card={"train_seeds": [0, 1]}), "card", 3) == 1
    assert auto_concurrency(_p(card={"workers": 4}), "card", 3) == 3
    assert auto_concurrency(_p(), "evonav", 3) == 1 and auto_concurrency(_p(), "eureka", 3) == 1


def test_the_param_overrides_and_is_checked():
    assert concurrency(_p(replication={"concurrent_searches": 1}), "card", 3) == 1
    assert concurrency(_p(replication={"concurrent_searches": 5}), "eureka", 3) == 3
    with pytest.raises(ValueError, match="concurrent_searches must be >= 1"):
        concurrency(_p(replication={"concurrent_searches": 0}), "card", 3)


def test_split_workers_copies_and_divides():
    p = _p(stage3={"workers": 5, "train_seeds": [0]})
    q = split_workers(p, 2)
    assert [q[g]["workers"] for g in ("stage1", "stage2", "stage3", "eureka", "card")] == [1, 1, 2, 2, 2]
    assert p["stage3"]["workers"] == 5 and "workers" not in p["card"]  # the caller's untouched
    assert split_workers(p, 1) == p
    assert group_workers({"stage3": {}}, "card") == 2  # default


@pytest.mark.parametrize("preset", ["laptop", "workstation", "paper"])
def test_presets_run_card_searches_side_by_side_where_cores_idle(preset):
    p = load_preset(preset)
    n = len(p["replication"]["search_seeds"])
    assert concurrency(p, "evonav", n) == 1 and concurrency(p, "eureka", n) == 1
    assert 1 <= concurrency(p, "card", n) <= n
