"""Stage ``stage2``: lightweight proxy rollouts on Stage I's evolved candidates (params
``stage2``, ``eval``, ``sim``, ``llm``, ``seed``; ``search`` and the ``stage3`` schedule for the
search-budget check, :func:`evonav.search.budget.check_evonav`). Persistent output: a killed run
resumes."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from evonav.search.budget import check_evonav
from evonav.search.stage2 import config_from_params
from evonav.stages._common import with_setting
from evonav.stages._refine import run_refine_stage


def run(params: dict[str, Any], outdir: str | os.PathLike, setting: str | None = None
        ) -> dict[str, Any]:
    """Stage II in ``setting`` (DVC ``foreach``; None = the first of ``settings``)."""
    params = with_setting(params, setting)
    schedule = check_evonav(params)  # EvoNav within the search budget (search.budget: equal)
    budget = schedule.to_dict() if schedule else None
    s = params["stage2"]
    return run_refine_stage(params, outdir, stage="stage2", config=config_from_params(params),
                            input_path=Path(s.get("input", "out/stage1/population.json")),
                            population=s.get("population"), budget=budget)
