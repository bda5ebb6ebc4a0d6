"""Stage II: lightweight proxy rollouts (paper Sec. 4.3.2). The loop is
:class:`evonav.search.refine.RefineSearch`; this module maps params ``stage2`` onto it.

Defaults follow the paper: a lightweight proxy A2C trained from scratch for K2 steps, E2
evaluation episodes of horizon T_short, G2 rounds. ``stage2.human_num`` (default
``eval.human_num``) is the crowd size of both training and evaluation."""

from __future__ import annotations

from typing import Any, Mapping

from evonav.search.refine import RefineConfig


def config_from_params(params: Mapping[str, Any]) -> RefineConfig:
    s = params["stage2"]
    h = int(s.get("human_num") or params.get("eval", {}).get("human_num", 20))
    return RefineConfig(stage="stage2", rounds=int(s["rounds"]), train_steps=int(s["train_steps"]),
                        algo=s.get("algo", "a2c_proxy"), policy=s.get("policy", "proxy_a2c"),
                        train_seeds=tuple(int(x) for x in s.get("train_seeds", [0])),
                        eval_episodes=int(s["eval_episodes"]),
                        horizon_steps=s.get("horizon_steps", 100), human_nums=(h,),
                        sim=dict(params.get("sim") or {}), workers=int(s.get("workers", 2)),
                        timeout_s=s.get("timeout_s"), limits=dict(s.get("sandbox") or {}),
                        backend=s.get("backend", "process"), ray_address=s.get("ray_address"),
                        seed=int(params.get("seed", 0)))
