"""Stage III: full refinement (paper Sec. 4.3.3). The loop is
:class:`evonav.search.refine.RefineSearch`; this module maps params ``stage3`` onto it.

Full policies (the CrowdNav++-class attention policy with PPO) are trained for K3 steps per
candidate and training seed with ``stage3.human_num`` humans (default ``eval.human_num``),
evaluated on E3 full-length episodes at every human count in ``stage3.human_nums``; the metric
tuple at the training crowd size drives the refinement and the final ranking R3."""

from __future__ import annotations

from typing import Any, Mapping

from evonav.search.refine import RefineConfig


def config_from_params(params: Mapping[str, Any]) -> RefineConfig:
    s = params["stage3"]
    h = int(s.get("human_num") or params.get("eval", {}).get("human_num", 20))
    hs = [int(x) for x in s.get("human_nums", [h])]
    hs = [h] + [x for x in hs if x != h]
    return RefineConfig(stage="stage3", rounds=int(s["rounds"]), train_steps=int(s["train_steps"]),
                        algo=s.get("algo", "ppo_laptop"), policy=s.get("policy", "crowdnav_laptop"),
                        train_seeds=tuple(int(x) for x in s.get("train_seeds", [0])),
                        eval_episodes=int(s["eval_episodes"]), horizon_steps=None,
                        human_nums=tuple(hs), sim=dict(params.get("sim") or {}),
                        workers=int(s.get("workers", 2)), timeout_s=s.get("timeout_s"),
                        limits=dict(s.get("sandbox") or {}),
                        backend=s.get("backend", "process"), ray_address=s.get("ray_address"), seed=int(params.get("seed", 0)))
