"""Searches side by side: how many of one method's searches fill the machine's training workers,
and the params each of them runs with (its share of the workers). Used by the ``replication``
stage (:mod:`evonav.stages.replication`), which runs one method's search once per search seed,
and by ``evonav plan`` to price it.
"""

from __future__ import annotations

import copy
from typing import Any, Mapping

#: Search groups whose ``workers`` a concurrent search gets its share of.
WORKER_GROUPS = ("stage1", "stage2", "stage3", "eureka", "card")


def group_workers(params: Mapping[str, Any], group: str) -> int:
    """A search group's parallel workers (Eureka and CARD inherit Stage III's; default 2)."""
    g = dict(params.get(group) or {})
    w = g.get("workers")
    if w is None and group in ("eureka", "card"):
        w = (params.get("stage3") or {}).get("workers")
    return max(1, int(w or 2))


def auto_concurrency(params: Mapping[str, Any], method: str, n_searches: int) -> int:
    """How many of ``method``'s ``n_searches`` searches to run side by side by default: CARD
    trains one candidate (x its training seeds) at a time, so one search keeps only
    ``len(train_seeds)`` of its workers busy and ``workers // len(train_seeds)`` searches fill
    them; EvoNav and Eureka fill their workers themselves (1)."""
    if method != "card":
        return 1
    g = dict(params.get("card") or {})
    seeds = g.get("train_seeds") or (params.get("stage3") or {}).get("train_seeds") or [0]
    return max(1, min(int(n_searches), group_workers(params, "card") // max(1, len(seeds))))


def concurrency(params: Mapping[str, Any], method: str, n_searches: int) -> int:
    """``replication.concurrent_searches`` resolved (null = :func:`auto_concurrency`), at most
    ``n_searches`` and at least 1; refuses a value below 1."""
    v = (params.get("replication") or {}).get("concurrent_searches")
    if v is None:
        return auto_concurrency(params, method, n_searches)
    if int(v) < 1:
        raise ValueError(f"replication.concurrent_searches must be >= 1 or null, got {v!r}")
    return max(1, min(int(v), max(1, int(n_searches))))


def split_workers(params: Mapping[str, Any], concurrent: int) -> dict[str, Any]:
    """A copy of ``params`` whose search groups each get ``workers // concurrent`` (at least 1)."""
    p = copy.deepcopy(dict(params))
    if concurrent > 1:
        for g in WORKER_GROUPS:
            if isinstance(p.get(g), dict):
                p[g]["workers"] = max(1, group_workers(params, g) // int(concurrent))
    return p


__all__ = ["WORKER_GROUPS", "group_workers", "auto_concurrency", "concurrency", "split_workers"]
