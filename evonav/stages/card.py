"""Stage ``card``: the CARD baseline for one simulator setting (params ``card``, the ``stage3``
training recipe, ``search`` (the budget), ``sim``, ``eval``, ``llm``, ``seed``). Persistent
output: a killed run resumes. See :mod:`evonav.search.card`, :mod:`evonav.search.budget` (how
the iterations follow from the budget) and :mod:`evonav.stages._baseline`."""

from __future__ import annotations

import os
from typing import Any

from evonav.search.budget import Schedule, card_schedule
from evonav.search.card import CardConfig, CardSearch
from evonav.stages._baseline import run_baseline

LOOP_KEYS = ("iterations", "threshold", "bank_episodes", "skip_training_on_tpe_fail",
             "log_points", "log_interval", "max_tries")


def config_from_params(params: dict[str, Any], schedule: Schedule | None = None) -> CardConfig:
    """The loop config: the ``card`` group, with iterations set by the search budget
    (``schedule``, default :func:`~evonav.search.budget.card_schedule`)."""
    g = params["card"]
    s = schedule or card_schedule(params)
    return CardConfig(**{**{k: g[k] for k in LOOP_KEYS if k in g}, **s.loop})


def _summary(search: CardSearch) -> dict[str, Any]:
    rows = search.history_rows()
    tpe = [r for r in rows if r["tpe_passed"] is not None and r["iteration"] > 0]
    return {"score_kind": "success rate of the trained policy's bank rollouts",
            "iterations": len(rows), "valid_samples": sum(r["valid"] for r in rows),
            "trained": sum(r["trained"] for r in rows),
            "tpe_checks": len(tpe), "tpe_failed": sum(not r["tpe_passed"] for r in tpe),
            "skip_training_on_tpe_fail": search.cfg.skip_training_on_tpe_fail,
            "bank_size": len(search.bank),
            # evaluation outside the trainings (parent process): bank rollouts and TPE re-scoring
            "rollout_wall_s": sum(it.get("rollout_wall_s", 0.0) for it in search.iterations),
            "rollout_cpu_s": sum(it.get("rollout_cpu_s", 0.0) for it in search.iterations),
            "tpe_wall_s": sum(it.get("tpe_wall_s", 0.0) for it in search.iterations)}


def run(params: dict[str, Any], outdir: str | os.PathLike, setting: str | None = None
        ) -> dict[str, Any]:
    schedule = card_schedule(params)  # the budget, derived once here
    cfg = config_from_params(params, schedule)
    return run_baseline(params, outdir, stage="card", setting=setting, schedule=schedule,
                        make_search=lambda p, t, chat, out, log: CardSearch(cfg, t, chat, out,
                                                                            log=log),
                        summarise=_summary)
