"""Stage ``eureka``: the Eureka baseline for one simulator setting (params ``eureka``, the
``stage3`` training recipe, ``search`` (the budget), ``sim``, ``eval``, ``llm``, ``seed``).
Persistent output: a killed run resumes. See :mod:`evonav.search.eureka`,
:mod:`evonav.search.budget` (how iterations and samples follow from the budget) and
:mod:`evonav.stages._baseline`."""

from __future__ import annotations

import os
from typing import Any

from evonav.search.budget import Schedule, eureka_schedule
from evonav.search.eureka import EurekaConfig, EurekaSearch
from evonav.stages._baseline import run_baseline

LOOP_KEYS = ("iterations", "samples", "context")


def config_from_params(params: dict[str, Any], schedule: Schedule | None = None) -> EurekaConfig:
    """The loop config: the ``eureka`` group, with iterations / samples / last_samples set by
    the search budget (``schedule``, default :func:`~evonav.search.budget.eureka_schedule`)."""
    g = params["eureka"]
    s = schedule or eureka_schedule(params)
    return EurekaConfig(**{**{k: g[k] for k in LOOP_KEYS if k in g}, **s.loop})


def _summary(search: EurekaSearch) -> dict[str, Any]:
    rows = search.history_rows()
    return {"score_kind": "max training-time success rate", "iterations": len(search.iterations),
            "samples": len(rows), "valid_samples": sum(r["valid"] for r in rows),
            "measured_samples": sum(r["success"] is not None for r in rows),
            "execute_rate": (sum(r["success"] is not None for r in rows) / len(rows)) if rows
            else 0.0}


def run(params: dict[str, Any], outdir: str | os.PathLike, setting: str | None = None
        ) -> dict[str, Any]:
    schedule = eureka_schedule(params)  # the budget, derived once here
    cfg = config_from_params(params, schedule)
    return run_baseline(params, outdir, stage="eureka", setting=setting, schedule=schedule,
                        make_search=lambda p, t, chat, out, log: EurekaSearch(cfg, t, chat, out,
                                                                              log=log),
                        summarise=_summary)
