"""Stage II: lightweight proxy rollouts (paper Sec. 4.3.2). The loop is
:class:`evonav.search.refine.RefineSearch`; this module maps params ``stage2`` onto it.

Defaults follow the paper: a lightweight proxy A2C trained from scratch for K2 steps, E2
evaluation episodes of horizon T_short, G2 rounds. ``stage2.human_num`` (default
``eval.human_num``) is the crowd size of both training and evaluation."""

from __future__ import annotations

from typing import Any, Mapping

from evonav.search.refine import RefineConfig, config_from_group


def config_from_params(params: Mapping[str, Any]) -> RefineConfig:
    s = params["stage2"]
    return config_from_group(params, "stage2", algo="a2c_proxy", policy="proxy_a2c",
                             horizon_steps=s.get("horizon_steps", 100))
