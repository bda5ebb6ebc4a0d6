"""RL for Stages II and III: policies (:mod:`.policies`), training with a candidate or built-in
reward (:mod:`.train`, whose parts are :mod:`.reward_spec`, :mod:`.algo`, :mod:`.envs`,
:mod:`.model`, :mod:`.curve`, :mod:`.result` and :mod:`.confinement`), evaluation of trained
policies (:mod:`.evaluate`) and parallel execution (:mod:`.workers`, whose parts are
:mod:`.tasks`, :mod:`.isolated`, :mod:`.local_pool` and :mod:`.ray_backend`).

Names are imported lazily (``from evonav.rl import train_candidate`` works) so that
``import evonav.rl`` stays cheap and does not import torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "policies": ("ExtractorWidths", "PolicyConfig", "POLICY_PRESETS", "get_policy_config",
                 "CrowdAttnExtractor", "CrowdNavGRUPolicy", "RobotHistoryWrapper"),
    "train": ("RewardSpec", "AlgoConfig", "ALGO_PRESETS", "get_algo_config", "TrainResult",
              "train_candidate", "load_model"),
    "evaluate": ("SB3RobotPolicy", "load_policy", "evaluate_model", "seed_mean_std",
                 "failed_metrics"),
    "workers": ("TrainTask", "run_trainings", "run_isolated", "ray_available"),
}
_WHERE = {name: mod for mod, names in _EXPORTS.items() for name in names}

__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    mod = _WHERE.get(name)
    if mod is None:
        raise AttributeError(f"module 'evonav.rl' has no attribute {name!r}")
    return getattr(importlib.import_module(f"evonav.rl.{mod}"), name)


def __dir__() -> list[str]:
    return __all__
