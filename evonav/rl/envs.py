"""The envs of a training: the simulator config a run resolves (:func:`resolve_sim_config`,
:func:`training_sim_config`), the training seed stream (:func:`training_env_seed`), the VecEnv
factory (:data:`EnvFactory`, :func:`default_env_factory`: the batched ``CrowdNavVecEnv``) and
the wrappers SB3 needs around it (:func:`finite_action_space`; :func:`wrap_learner_env`: reward
scaling only the learner sees).
"""

from __future__ import annotations

from typing import Any, Callable, Mapping

import numpy as np

from evonav.rl.algo import AlgoConfig

#: ``env_factory(sim_cfg, num_envs, reward, seed) -> VecEnv``.
EnvFactory = Callable[[Any, int, Any, int], Any]


def default_env_factory(sim_cfg: Any, num_envs: int, reward: Any, seed: int) -> Any:
    """The batched simulator ``CrowdNavVecEnv`` with ``reward`` (builtin name or hook)."""
    from evonav.sim.env import CrowdNavVecEnv

    return CrowdNavVecEnv(num_envs, sim_cfg, reward=reward, seed=seed)


#: Per-component bound (m/s) declared to SB3 for an env whose action space is unbounded.
ACTION_BOUND = 10.0


def finite_action_space(venv: Any, bound: float = ACTION_BOUND) -> Any:
    """SB3 needs a finite Box; the simulator's is unbounded like CrowdNav++'s (the world clips
    by norm to v_pref). Declare ``Box(-bound, bound)``: SB3 clips samples per component to it
    before the env's norm clip, which with ``bound`` >> v_pref (1 m/s) changes no action in
    practice. Spaces that are already finite are left alone."""
    from gymnasium import spaces
    from stable_baselines3.common.vec_env import VecEnvWrapper

    sp = venv.action_space
    if not isinstance(sp, spaces.Box) or (np.isfinite(sp.low).all() and np.isfinite(sp.high).all()):
        return venv
    box = spaces.Box(-bound, bound, sp.shape, np.float32)

    class _FiniteActions(VecEnvWrapper):
        def __init__(self, v: Any) -> None:
            super().__init__(v, action_space=box)

        def reset(self) -> Any:
            return self.venv.reset()

        def step_wait(self) -> Any:
            return self.venv.step_wait()

    return _FiniteActions(venv)


def resolve_sim_config(sim_cfg: Any) -> Any:
    """``None`` -> default ``SimConfig``; a mapping (e.g. params.yaml ``sim:``; ``setting`` picks
    the preset) -> ``SimConfig.from_dict``; a ``SimConfig`` is passed through."""
    if sim_cfg is None or isinstance(sim_cfg, Mapping):
        from evonav.sim.config import SimConfig

        return SimConfig.from_dict(dict(sim_cfg or {}))
    return sim_cfg


def training_env_seed(seed: int) -> int:
    """The env's seed for training run ``seed``. The simulator draws each training episode's
    scenario seed from ``SeedSequence(seed)`` inside the training block of the seed manifest,
    so training never sees an evaluation scenario and distinct runs get distinct streams."""
    if seed < 0:
        raise ValueError(f"training seed must be >= 0, got {seed}")
    return int(seed)


def training_sim_config(sim_cfg: Any, algo: AlgoConfig) -> Any:
    """The simulator config the *training* env gets: ``sim_cfg`` with ``timeout_truncates`` on
    when ``algo.bootstrap_timeouts`` (objects without ``replace`` are passed through)."""
    if algo.bootstrap_timeouts and hasattr(sim_cfg, "replace"):
        return sim_cfg.replace(timeout_truncates=True)
    return sim_cfg


def wrap_learner_env(venv: Any, algo: AlgoConfig) -> Any:
    """Wrappers only the learner sees (outside ``VecMonitor``, so logged returns stay raw):
    reward scaling by the running return std when ``algo.normalize_reward``."""
    if not algo.normalize_reward:
        return venv
    from stable_baselines3.common.vec_env import VecNormalize

    return VecNormalize(venv, norm_obs=False, norm_reward=True, gamma=algo.gamma)


__all__ = ["EnvFactory", "default_env_factory", "ACTION_BOUND", "finite_action_space",
           "resolve_sim_config", "training_env_seed", "training_sim_config", "wrap_learner_env"]
