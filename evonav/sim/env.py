"""Environments over :class:`World`: an SB3 ``VecEnv`` (all envs stepped in one call) and a
single-env ``gymnasium.Env`` registered as ``evonav/CrowdNav-v0``.

Episode seeds: the vec env takes each new episode's scenario seed either from a given list (an
evaluation manifest, consumed in order, one seed per episode across all envs) or, for training,
from ``numpy.random.SeedSequence(seed)``-derived integers in ``[base_seed, 2**31)``.
"""

from __future__ import annotations

import time
from typing import Any, Callable, Iterable, Mapping, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from .config import SimConfig
from .record import EpisodeRecord
from .rewards import CrowdNavReward, RewardFn, make_reward
from .world import OUTCOME_NAMES, TIMEOUT, World

#: Training seeds are drawn from [TRAIN_SEED_BASE, 2**31) (disjoint from evaluation manifests).
TRAIN_SEED_BASE = 10_000_000
SEED_MAX = 2**31


def observation_space(config: SimConfig) -> spaces.Dict:
    """The observation space (float32 Boxes): robot_node (7,), temporal_edges (2,),
    spatial_edges (H_max, 2(K+1)), visible_masks (H_max,) in [0, 1], detected_human_num (1,)."""
    f = np.float32
    hm = config.max_human_num
    return spaces.Dict({
        "robot_node": spaces.Box(-np.inf, np.inf, (7,), f),
        "temporal_edges": spaces.Box(-np.inf, np.inf, (2,), f),
        "spatial_edges": spaces.Box(-np.inf, np.inf, (hm, 2 * (config.predict_steps + 1)), f),
        "visible_masks": spaces.Box(0.0, 1.0, (hm,), f),
        "detected_human_num": spaces.Box(0.0, np.inf, (1,), f),
    })


def action_space(config: SimConfig) -> spaces.Box:
    """(vx, vy) in m/s, Box [-action_bound, action_bound]^2 (CrowdNav++'s is unbounded; SB3 needs
    finite bounds, the default 1000 never binds in practice); the world clips by norm to v_pref."""
    b = float(config.action_bound)
    return spaces.Box(-b, b, (2,), np.float32)


class SeedStream:
    """Episode seeds: from ``seeds`` in order (evaluation), else drawn from ``SeedSequence(seed)``
    (training, in [base, 2**31)). ``next()`` raises ``StopIteration`` when a list is exhausted."""

    def __init__(self, seed: int | None = None, seeds: Sequence[int] | None = None,
                 base: int = TRAIN_SEED_BASE) -> None:
        self._list = None if seeds is None else [int(s) for s in seeds]
        if self._list is not None:
            bad = [s for s in self._list if not 0 <= s < 2**32]
            if bad:
                raise ValueError(f"episode seeds must be in [0, 2**32): {bad[:5]}")
        self._pos = 0
        self._rng = np.random.default_rng(np.random.SeedSequence(seed))
        self._base = int(base)

    def next(self) -> int:
        if self._list is not None:
            if self._pos >= len(self._list):
                raise StopIteration("the episode seed list is exhausted")
            s = self._list[self._pos]
            self._pos += 1
            return s
        return int(self._rng.integers(self._base, SEED_MAX))

    @property
    def remaining(self) -> int | None:
        return None if self._list is None else len(self._list) - self._pos


class BatchedVecEnv(VecEnv):
    """A ``VecEnv`` whose N envs live in one Python object (a batched simulator): SB3's
    per-env attribute and method access all answer from that object."""

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [getattr(self, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: Any = None,
                   **method_kwargs: Any) -> list[Any]:
        fn = getattr(self, method_name)
        return [fn(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: Any, indices: Any = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]


class CrowdNavVecEnv(BatchedVecEnv):
    """N CrowdNav++ envs stepped in one call (SB3 ``VecEnv``).

    Args:
        num_envs: N.
        config: :class:`SimConfig` (default: the ``random`` preset).
        reward: None / "crowdnav" (built-in), a :class:`RewardFn`, or a Python
            ``compute_reward(inst, traj)`` callable.
        seed: seeds the training seed stream (and SB3's ``seed()``).
        seeds: fixed list of episode seeds (evaluation); when exhausted, finished envs keep
            their terminal state and are marked inactive (``info["inactive"] = True``, reward 0).
        record: keep :class:`EpisodeRecord` s of finished episodes (see :meth:`pop_records`).
        policy_name: stored in the records.

    ``step`` returns (obs dict of (N, ...) float32, rewards (N,) float32, dones (N,) bool, infos).
    On episode end, infos[i] holds ``terminal_observation``, ``outcome`` (success / collision /
    timeout), ``episode`` = {"r", "l", "t"} like SB3's Monitor, ``seed``, and
    ``TimeLimit.truncated`` (True on timeout only if ``config.timeout_truncates``); the returned
    obs is then the first observation of the next episode.
    """

    def __init__(self, num_envs: int, config: SimConfig | None = None,
                 reward: RewardFn | Callable | str | None = None, seed: int | None = None,
                 seeds: Sequence[int] | None = None, record: bool = False,
                 policy_name: str = "") -> None:
        config = config or SimConfig()
        self.config = config
        self.world = World(config, num_envs, record=record)
        self.reward_fn = make_reward(reward)
        self._seed_arg = seed
        self._stream = SeedStream(seed, seeds)
        self.policy_name = policy_name
        self._records: list[EpisodeRecord] = []
        self._ep_return = np.zeros(num_envs)
        self._ep_len = np.zeros(num_envs, np.int64)
        self._t0 = time.time()
        self._actions: np.ndarray | None = None
        self._obs = None
        self.render_mode = None
        super().__init__(num_envs, observation_space(config), action_space(config))

    # ---------------------------------------------------------------- helpers
    def _start(self, ids: np.ndarray) -> np.ndarray:
        """Reset envs ``ids`` with the next seeds; returns the ids actually started."""
        started, seeds = [], []
        for i in ids.tolist():
            try:
                seeds.append(self._stream.next())
                started.append(i)
            except StopIteration:
                self.world.deactivate([i])
        st = np.asarray(started, dtype=np.int64)
        if st.size:
            self.world.reset(st, seeds)
            self.reward_fn.reset(self.world, st)
            self._ep_return[st] = 0.0
            self._ep_len[st] = 0
        return st

    # ---------------------------------------------------------------- VecEnv API
    def reset(self) -> dict[str, np.ndarray]:
        """Start new episodes in all envs (seeds from the stream; ``seed()`` restarts it)."""
        if any(s is not None for s in self._seeds):
            self._stream = SeedStream(self._seeds[0], self._stream._list)
            self._reset_seeds()
        self.world.active[:] = False
        self._start(np.arange(self.num_envs))
        self._obs = self.world.observe()
        return {k: v.copy() for k, v in self._obs.items()}

    def step_async(self, actions: np.ndarray) -> None:
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != (self.num_envs, 2):
            if a.size != 2 * self.num_envs:
                raise ValueError(f"actions must have shape ({self.num_envs}, 2), got {a.shape}")
            a = a.reshape(self.num_envs, 2)
        self._actions = a

    def step_wait(self):  # type: ignore[override]
        if self._actions is None:
            raise RuntimeError("step_wait called without step_async")
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        w = self.world
        act = w.active.copy()
        ids = np.nonzero(act)[0]
        w.step(self._actions)
        self._actions = None
        rew = np.zeros(self.num_envs)
        if ids.size:
            rew[ids] = self.reward_fn(w, ids)
        w.set_rewards(rew)
        self._ep_return[ids] += rew[ids]
        self._ep_len[ids] += 1
        obs = w.observe(out=self._obs)
        dones = w.done & act
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        done_ids = np.nonzero(dones)[0]
        if done_ids.size:
            now = round(time.time() - self._t0, 6)
            for i in done_ids.tolist():
                code = int(w.outcome[i])
                info = infos[i]
                info["terminal_observation"] = {k: v[i].copy() for k, v in obs.items()}
                info["outcome"] = OUTCOME_NAMES[code]
                info["seed"] = int(w.seeds[i])
                info["episode"] = {"r": float(self._ep_return[i]), "l": int(self._ep_len[i]),
                                   "t": now}
                info["TimeLimit.truncated"] = bool(code == TIMEOUT and
                                                   self.config.timeout_truncates)
                if w.record:
                    self._records.append(w.episode_record(i, policy=self.policy_name))
            started = self._start(done_ids)
            if started.size:
                fresh = w.observe(started)
                for k in obs:
                    obs[k][started] = fresh[k]
        for i in np.nonzero(~act)[0].tolist():
            infos[i]["inactive"] = True
        if isinstance(self.reward_fn, CrowdNavReward) and ids.size:
            for i in ids.tolist():
                if self.reward_fn.last_danger[i]:
                    infos[i]["danger"] = True
                    infos[i]["danger_dist"] = float(self.reward_fn.last_danger_dist[i])
        return ({k: v.copy() for k, v in obs.items()}, rew.astype(np.float32), dones, infos)

    def close(self) -> None:
        return None

    def seed(self, seed: int | None = None) -> Sequence[int | None]:  # type: ignore[override]
        """Restart the training seed stream from ``seed`` at the next reset."""
        self._seeds = [seed] * self.num_envs
        return [seed] * self.num_envs

    # ---------------------------------------------------------------- extras
    def pop_records(self) -> list[EpisodeRecord]:
        """Finished episodes recorded since the last call (needs ``record=True``)."""
        out, self._records = self._records, []
        return out

    @property
    def all_inactive(self) -> bool:
        """True once a fixed seed list is exhausted and every env has finished."""
        return not bool(self.world.active.any())


class CrowdNavEnv(gym.Env):
    """One CrowdNav++ env (gymnasium API), a thin view of a one-env :class:`World`.

    ``reset(seed=s)`` plays scenario seed ``s`` and seeds the env's generator; ``reset()`` without
    a seed draws the next scenario seed from that generator. ``step`` returns (obs, reward,
    terminated, truncated, info); a timeout is ``terminated`` (CrowdNav++) unless
    ``config.timeout_truncates``. ``info["outcome"]`` is set at episode end.

    Args:
        config: :class:`SimConfig` or a mapping for :meth:`SimConfig.from_dict` (default preset
            ``random``).
        reward: as for :class:`CrowdNavVecEnv`.
        record: keep the last finished episode as :attr:`last_record`.
    """

    metadata = {"render_modes": []}

    def __init__(self, config: SimConfig | Mapping[str, Any] | None = None,
                 reward: RewardFn | Callable | str | None = None, record: bool = False,
                 render_mode: str | None = None) -> None:
        if config is None:
            config = SimConfig()
        elif not isinstance(config, SimConfig):
            config = SimConfig.from_dict(config)
        if render_mode is not None:
            raise ValueError("CrowdNavEnv has no built-in render modes (see evonav.sim.render)")
        self.config = config
        self.world = World(config, 1, record=record)
        self.reward_fn = make_reward(reward)
        self.observation_space = observation_space(config)
        self.action_space = action_space(config)
        self.render_mode = None
        self.last_record: EpisodeRecord | None = None
        self._started = False

    def _obs(self) -> dict[str, np.ndarray]:
        o = self.world.observe()
        return {k: v[0] for k, v in o.items()}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        ep_seed = int(seed) if seed is not None else int(self.np_random.integers(TRAIN_SEED_BASE,
                                                                                  SEED_MAX))
        if options and "scenario_seed" in options:
            ep_seed = int(options["scenario_seed"])
        self.world.reset([0], [ep_seed])
        self.reward_fn.reset(self.world, np.array([0]))
        self._started = True
        return self._obs(), {"seed": ep_seed}

    def step(self, action: np.ndarray):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=np.float64).reshape(1, 2)
        w = self.world
        w.step(a)
        r = float(self.reward_fn(w, np.array([0]))[0])
        w.set_rewards(np.array([r]))
        obs = self._obs()
        info: dict[str, Any] = {}
        terminated = truncated = False
        if w.done[0]:
            code = int(w.outcome[0])
            info["outcome"] = OUTCOME_NAMES[code]
            if code == TIMEOUT and self.config.timeout_truncates:
                truncated = True
            else:
                terminated = True
            if w.record:
                self.last_record = w.episode_record(0)
            self._started = False
        return obs, r, terminated, truncated, info


ENV_ID = "evonav/CrowdNav-v0"


def register_env() -> None:
    """Register ``evonav/CrowdNav-v0`` with gymnasium (idempotent)."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="evonav.sim.env:CrowdNavEnv")


register_env()
