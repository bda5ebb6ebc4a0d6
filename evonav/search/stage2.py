"""Stage II: lightweight proxy rollouts (paper Sec. 4.3.2). The loop is
:class:`evonav.search.refine.RefineSearch`; this module maps params ``stage2`` onto it.

Defaults follow the paper: a lightweight proxy A2C trained from scratch for K2 steps, E2
evaluation episodes of horizon T_short (``stage2.horizon_steps``), G2 rounds.
``stage2.human_num`` (default ``eval.human_num``) is the crowd size of both training and
evaluation. ``stage2.outcome_horizon`` (default ``full``) counts each episode's outcome at the
full episode length, an episode still running at T_short being played on
(:mod:`evonav.rl.horizon`); ``short`` counts it at T_short, as a timeout (the evaluation before).
The keep rule of the lineages is ``stage2.keep_rule`` (:mod:`evonav.search.keep`)."""

from __future__ import annotations

from typing import Any, Mapping

from evonav.search.refine import RefineConfig, config_from_group


def config_from_params(params: Mapping[str, Any]) -> RefineConfig:
    s = params["stage2"]
    return config_from_group(params, "stage2", algo="a2c_proxy", policy="proxy_a2c",
                             horizon_steps=s.get("horizon_steps", 100))
