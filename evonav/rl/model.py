"""The SB3 model of a training: :func:`build_model` constructs the SB3 / sb3-contrib algorithm
(A2C, PPO, or RecurrentPPO for a recurrent policy) for an env, :func:`load_model` loads a saved
``model.zip`` back without unpickling anything from it (:mod:`evonav.rl.safe_load`), and
:func:`resolve_device` turns the ``device`` param ("cpu" / "cuda" / "auto") into a torch device.
"""

from __future__ import annotations

import os
from typing import Any

from evonav.rl.algo import AlgoConfig
from evonav.rl.envs import finite_action_space
from evonav.rl.policies import PolicyConfig, get_policy_config, policy_spec


def build_model(algo: AlgoConfig, policy: PolicyConfig, env: Any, *, seed: int,
                device: str = "cpu", obs_layout: Any = None) -> Any:
    """Construct the SB3 / sb3-contrib model for ``env`` (already wrapped for the policy, see
    ``wrap_env_for_policy``). An unbounded action space is given finite bounds
    (:func:`finite_action_space`). ``obs_layout``: the env gives flat observations of this
    :class:`~evonav.rl.flatobs.ObsLayout` (:class:`~evonav.rl.flatobs.FlatObsVecEnv`)."""
    if algo.algo != policy.algo:
        raise ValueError(f"algo config is {algo.algo!r} but policy {policy.name!r} is for "
                         f"{policy.algo!r}")
    env = finite_action_space(env)
    pol, kw = policy_spec(policy, obs_layout)
    lr: Any = algo.learning_rate
    if algo.lr_anneal:
        from stable_baselines3.common.utils import LinearSchedule

        lr = LinearSchedule(algo.learning_rate, 0.0, 1.0)  # progress_remaining 1 -> 0: lr -> 0
    common = dict(learning_rate=lr, n_steps=algo.n_steps, gamma=algo.gamma,
                  gae_lambda=algo.gae_lambda, ent_coef=algo.ent_coef, vf_coef=algo.vf_coef,
                  max_grad_norm=algo.max_grad_norm, policy_kwargs=kw, seed=seed, device=device,
                  verbose=0)
    if algo.algo == "a2c":
        from stable_baselines3 import A2C

        return A2C(pol, env, normalize_advantage=algo.normalize_advantage, **common)
    ppo_kw = dict(batch_size=algo.rollout_steps // algo.n_minibatches, n_epochs=algo.n_epochs,
                  clip_range=algo.clip_range, clip_range_vf=algo.clip_range_vf,
                  normalize_advantage=algo.normalize_advantage, target_kl=algo.target_kl)
    if policy.recurrence in ("gru", "srnn"):
        from sb3_contrib import RecurrentPPO

        return RecurrentPPO(pol, env, **common, **ppo_kw)
    from stable_baselines3 import PPO

    return PPO(pol, env, **common, **ppo_kw)


def load_model(path: str | os.PathLike, policy: PolicyConfig | str, device: str = "cpu") -> Any:
    """Load a model saved by :func:`~evonav.rl.train.train_candidate` (class chosen from the
    policy config) onto ``device`` ("cpu" | "cuda" | "auto") without unpickling anything from the
    file (it comes from a worker; see :mod:`evonav.rl.safe_load`). Models trained with Dict or
    with flat observations (``flat_obs``) both load; the file says which."""
    from evonav.rl.safe_load import safe_load

    policy = get_policy_config(policy)
    device = resolve_device(device)
    if policy.algo == "a2c":
        from stable_baselines3 import A2C as cls
    elif policy.recurrence in ("gru", "srnn"):
        from sb3_contrib import RecurrentPPO as cls
    else:
        from stable_baselines3 import PPO as cls
    return safe_load(cls, path, policy, device=device)


def resolve_device(device: str) -> str:
    """"auto" -> "cuda" when CUDA is present, else "cpu"; "cpu" / "cuda" / "cuda:N" as given
    (an explicit "cuda" without CUDA fails in torch with its own clear error)."""
    if not isinstance(device, str) or not (device in ("cpu", "auto") or device.startswith("cuda")):
        raise ValueError(f"device must be 'cpu', 'cuda' or 'auto', got {device!r}")
    if device == "auto":
        import torch

        return "cuda" if torch.cuda.is_available() else "cpu"
    return device


__all__ = ["build_model", "load_model", "resolve_device"]
