"""RL algorithm hyper-parameters: :class:`AlgoConfig` (SB3 names), the named presets
:data:`ALGO_PRESETS` and :func:`get_algo_config`, which resolves a preset name or a dict of
fields (params.yaml ``algo:``) into a config. The SB3 model itself is built in
:mod:`evonav.rl.model`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any, Literal, Mapping


@dataclass(frozen=True)
class AlgoConfig:
    """RL algorithm hyper-parameters (SB3 names). ``batch_size = num_envs * n_steps / n_minibatches``.

    Attributes:
        algo: "ppo" or "a2c" (PPO with a "gru" policy runs sb3-contrib RecurrentPPO).
        num_envs: parallel envs of the batched simulator (CrowdNav++: 16 processes).
        n_steps: rollout length per env per update (CrowdNav++: 30).
        n_epochs, n_minibatches: PPO epochs and minibatches per update (CrowdNav++: 5, 2).
        learning_rate: Adam (PPO; eps 1e-5, SB3's default) or RMSprop (A2C) step size.
        gamma, gae_lambda: discount and GAE lambda.
        clip_range: PPO ratio clip; clip_range_vf: value clip (None = off).
        ent_coef, vf_coef, max_grad_norm: loss weights and gradient clipping.
        normalize_advantage: per-minibatch advantage normalisation.
        normalize_reward: scale training rewards by a running std of the discounted return
            (SB3 ``VecNormalize(norm_obs=False, norm_reward=True)``; CrowdNav++: off). Only the
            learner sees scaled rewards; the logged episode returns and the saved policy are
            unchanged (no statistics are needed to run it).
        bootstrap_timeouts: report a timeout to the learner as a truncation, so its value is
            bootstrapped (CrowdNav++: off, a timeout is terminal with reward 0).
        target_kl: stop a PPO update's epochs early when the approximate KL exceeds 1.5x this
            (None = never; SB3's meaning).
        lr_anneal: anneal the learning rate linearly from ``learning_rate`` to 0 over the
            training's env-steps (SB3 ``LinearSchedule``; CleanRL's ``anneal_lr``; CrowdNav++:
            off). Left out of :meth:`to_dict` while False, so run keys made before the field
            existed stay valid.
    """

    algo: Literal["ppo", "a2c"] = "ppo"
    num_envs: int = 16
    n_steps: int = 30
    n_epochs: int = 5
    n_minibatches: int = 2
    learning_rate: float = 4e-5
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    clip_range_vf: float | None = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    normalize_advantage: bool = True
    normalize_reward: bool = False
    bootstrap_timeouts: bool = False
    target_kl: float | None = None
    lr_anneal: bool = False

    def __post_init__(self) -> None:
        if self.algo not in ("ppo", "a2c"):
            raise ValueError(f"AlgoConfig.algo must be 'ppo' or 'a2c', got {self.algo!r}")
        for n in ("num_envs", "n_steps", "n_epochs", "n_minibatches"):
            if int(getattr(self, n)) < 1:
                raise ValueError(f"AlgoConfig.{n} must be >= 1")
        if (self.algo == "ppo" and (self.num_envs * self.n_steps) % self.n_minibatches):
            raise ValueError("num_envs * n_steps must be divisible by n_minibatches")
        if not (self.learning_rate > 0 and math.isfinite(self.learning_rate)):
            raise ValueError("learning_rate must be a positive finite number")
        if not isinstance(self.lr_anneal, bool):
            raise ValueError(f"AlgoConfig.lr_anneal must be true or false, got {self.lr_anneal!r}")

    @property
    def rollout_steps(self) -> int:
        """Env steps per update (num_envs * n_steps)."""
        return self.num_envs * self.n_steps

    def to_dict(self) -> dict[str, Any]:
        """The fields as a dict (run keys hash it); ``lr_anneal`` only when True."""
        d = asdict(self)
        if not self.lr_anneal:
            del d["lr_anneal"]
        return d


#: Named hyper-parameter sets. "ppo_paper" = CrowdNav++ arguments.py; "ppo_laptop" = the laptop
#: recipe (issue 11 sweep, docs/fidelity.md "Training recipe and speed"): lr 3e-4, 16 envs x 64
#: steps, 4 epochs of batch 256, rewards scaled by the running return std, timeouts bootstrapped;
#: "ppo_laptop_v0" = the laptop recipe before issue 11 (no reward scaling, timeouts terminal);
#: "ppo_crowd" = ppo_laptop with 128 envs x 16 steps and 8 minibatches (issue 25, docs/fidelity.md
#: "Training at 20 humans"); "ppo_crowd_e1" = ppo_crowd with 1 epoch (8 minibatches of 256), the
#: laptop preset's 20-human recipe (with the crowd curriculum of params stage3.crowd and the width-64
#: network crowdnav_laptop_w64: SR 0.78 +- 0.02 at 20 humans after 2M env-steps, 3 seeds; width 32:
#: 0.74 +- 0.03 after 3M); "ppo_crowd_e2" = 2 epochs of minibatch 512 (width 32: 0.73 +- 0.07 after 3M,
#: 1.3x slower); "a2c_proxy" = SB3's A2C defaults (RMSprop lr 7e-4, n_steps 5) on 8 envs.
ALGO_PRESETS: dict[str, AlgoConfig] = {
    "ppo_paper": AlgoConfig(),
    "ppo_laptop": AlgoConfig(num_envs=16, n_steps=64, n_epochs=4, n_minibatches=4,
                             learning_rate=3e-4, clip_range_vf=None, normalize_reward=True,
                             bootstrap_timeouts=True),
    "ppo_laptop_v0": AlgoConfig(num_envs=16, n_steps=64, n_epochs=4, n_minibatches=4,
                                learning_rate=3e-4, clip_range_vf=None),
    # issue 25: the rollout shape of the best 20-human runs (benchmarks/crowd_recipe.py): 128 envs x
    # 16 steps, 4 epochs of minibatch 256; pair it with a crowd schedule (param `crowd`)
    "ppo_crowd": AlgoConfig(num_envs=128, n_steps=16, n_epochs=4, n_minibatches=8,
                            learning_rate=3e-4, clip_range_vf=None, normalize_reward=True,
                            bootstrap_timeouts=True),
    "ppo_crowd_e1": AlgoConfig(num_envs=128, n_steps=16, n_epochs=1, n_minibatches=8,
                               learning_rate=3e-4, clip_range_vf=None, normalize_reward=True,
                               bootstrap_timeouts=True),
    "ppo_crowd_e2": AlgoConfig(num_envs=128, n_steps=16, n_epochs=2, n_minibatches=4,
                               learning_rate=3e-4, clip_range_vf=None, normalize_reward=True,
                               bootstrap_timeouts=True),
    "a2c_proxy": AlgoConfig(algo="a2c", num_envs=8, n_steps=5, n_epochs=1, n_minibatches=1,
                            learning_rate=7e-4, gae_lambda=1.0, clip_range_vf=None),
}


def get_algo_config(cfg: str | AlgoConfig | Mapping[str, Any]) -> AlgoConfig:
    """Resolve a preset name, a dict of fields (optionally with ``preset`` as the base) or a config."""
    if isinstance(cfg, AlgoConfig):
        return cfg
    if isinstance(cfg, str):
        if cfg not in ALGO_PRESETS:
            raise ValueError(f"unknown algo preset {cfg!r}; choose from {sorted(ALGO_PRESETS)}")
        return ALGO_PRESETS[cfg]
    if isinstance(cfg, Mapping):
        d = dict(cfg)
        base = get_algo_config(d.pop("preset")) if "preset" in d else AlgoConfig()
        known = {f.name for f in fields(AlgoConfig)}
        bad = set(d) - known
        if bad:
            raise ValueError(f"unknown AlgoConfig keys: {sorted(bad)}")
        return replace(base, **d)
    raise TypeError(f"algo config must be a preset name, dict or AlgoConfig, got {type(cfg)}")


__all__ = ["AlgoConfig", "ALGO_PRESETS", "get_algo_config"]
