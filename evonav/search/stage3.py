"""Stage III: full refinement (paper Sec. 4.3.3). The loop is
:class:`evonav.search.refine.RefineSearch`; this module maps params ``stage3`` onto it.

Full policies (the CrowdNav++-class attention policy with PPO) are trained for K3 steps per
candidate and training seed with ``stage3.human_num`` humans (default ``eval.human_num``),
evaluated on E3 full-length episodes at every human count in ``stage3.human_nums``; the metric
tuple at the training crowd size drives the refinement and the final ranking R3."""

from __future__ import annotations

from typing import Any, Mapping

from evonav.search.refine import RefineConfig, config_from_group


def config_from_params(params: Mapping[str, Any]) -> RefineConfig:
    return config_from_group(params, "stage3", algo="ppo_laptop", policy="crowdnav_laptop",
                             horizon_steps=None,
                             extra_human_nums=params["stage3"].get("human_nums", ()))
