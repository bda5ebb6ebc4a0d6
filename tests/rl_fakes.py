"""A small fake of the simulator's batched env for the RL tests (same Dict observation space).

Dynamics: the robot moves with the (norm-clipped) action; humans walk straight with constant
velocity; a human is visible when within 5 m. Episodes end at the goal (success), on contact
(collision) or after ``horizon`` steps (timeout). Default reward: progress toward the goal
+10 / -20 at the end. A custom ``reward_fn(state) -> float`` may be passed (it may raise).
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv


def fake_obs_space(h_max: int = 20, edge_dim: int = 12) -> spaces.Dict:
    f = np.float32
    return spaces.Dict({
        "robot_node": spaces.Box(-np.inf, np.inf, (7,), f),
        "temporal_edges": spaces.Box(-np.inf, np.inf, (2,), f),
        "spatial_edges": spaces.Box(-np.inf, np.inf, (h_max, edge_dim), f),
        "visible_masks": spaces.Box(0.0, 1.0, (h_max,), f),
        "detected_human_num": spaces.Box(0.0, np.inf, (1,), f),
    })


class FakeCrowdVecEnv(VecEnv):
    """Fake ``CrowdNavVecEnv``: ``num_envs`` envs, ``h_max`` rows, ``human_num`` humans."""

    def __init__(self, num_envs: int = 4, h_max: int = 20, human_num: int = 5, seed: int = 0,
                 horizon: int = 40, reward_fn: Callable[[dict], float] | None = None):
        self.render_mode = None
        super().__init__(num_envs, fake_obs_space(h_max), spaces.Box(-1.0, 1.0, (2,), np.float32))
        self.h_max, self.human_num, self.horizon = h_max, human_num, horizon
        self.reward_fn = reward_fn
        self._rng = np.random.default_rng(seed)
        self._seeds: list[int | None] = [None] * num_envs
        n, h = num_envs, human_num
        self.pos = np.zeros((n, 2)); self.vel = np.zeros((n, 2)); self.goal = np.zeros((n, 2))
        self.hpos = np.zeros((n, h, 2)); self.hvel = np.zeros((n, h, 2))
        self.t = np.zeros(n, int)
        self._actions = np.zeros((n, 2))

    # --- scenario -------------------------------------------------------------------------
    def _reset_one(self, i: int) -> None:
        rng = self._rng
        if self._seeds[i] is not None:
            rng = np.random.default_rng(self._seeds[i])
            self._seeds[i] = None
        self.pos[i] = rng.uniform(-4, 4, 2)
        self.goal[i] = -self.pos[i]
        self.vel[i] = 0.0
        self.hpos[i] = rng.uniform(-5, 5, (self.human_num, 2))
        self.hvel[i] = rng.uniform(-0.5, 0.5, (self.human_num, 2))
        self.t[i] = 0

    def _obs(self) -> dict[str, np.ndarray]:
        n, hm = self.num_envs, self.h_max
        rel = self.hpos - self.pos[:, None, :]                       # (n, h, 2)
        dist = np.linalg.norm(rel, axis=2)
        vis = dist < 5.0
        se = np.full((n, hm, 12), 15.0, np.float32)
        mask = np.zeros((n, hm), np.float32)
        for i in range(n):
            order = np.argsort(np.where(vis[i], dist[i], np.inf))[: int(vis[i].sum())]
            for r, j in enumerate(order):
                traj = [rel[i, j] + k * 0.25 * self.hvel[i, j] for k in range(6)]
                se[i, r] = np.concatenate(traj)
                mask[i, r] = 1.0
        robot = np.concatenate([self.pos, np.full((n, 1), 0.3), self.goal, np.ones((n, 1)),
                                np.full((n, 1), np.pi / 2)], axis=1).astype(np.float32)
        return {"robot_node": robot, "temporal_edges": self.vel.astype(np.float32),
                "spatial_edges": se, "visible_masks": mask,
                "detected_human_num": np.maximum(mask.sum(1, keepdims=True), 1).astype(np.float32)}

    # --- VecEnv API -----------------------------------------------------------------------
    def reset(self) -> dict[str, np.ndarray]:
        for i in range(self.num_envs):
            self._reset_one(i)
        return self._obs()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, 2)

    def step_wait(self):  # type: ignore[override]
        a = self._actions
        norm = np.linalg.norm(a, axis=1, keepdims=True)
        a = np.where(norm > 1.0, a / np.maximum(norm, 1e-12), a)
        d0 = np.linalg.norm(self.goal - self.pos, axis=1)
        self.pos = self.pos + 0.25 * a
        self.vel = a
        self.hpos = self.hpos + 0.25 * self.hvel
        self.t += 1
        d1 = np.linalg.norm(self.goal - self.pos, axis=1)
        dmin = np.linalg.norm(self.hpos - self.pos[:, None], axis=2).min(axis=1) - 0.6
        rew = np.zeros(self.num_envs, np.float32)
        dones = np.zeros(self.num_envs, bool)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for i in range(self.num_envs):
            outcome = None
            if dmin[i] < 0:
                outcome = "collision"
            elif d1[i] < 0.3:
                outcome = "success"
            elif self.t[i] >= self.horizon:
                outcome = "timeout"
            if self.reward_fn is not None:
                rew[i] = float(self.reward_fn({"pos": self.pos[i].copy(), "goal": self.goal[i],
                                               "step": int(self.t[i])}))
            else:
                rew[i] = 2.0 * (d0[i] - d1[i]) + {"success": 10.0, "collision": -20.0}.get(outcome, 0)
            if outcome is not None:
                dones[i] = True
                infos[i]["outcome"] = outcome
                infos[i]["TimeLimit.truncated"] = outcome == "timeout"
        obs = self._obs()
        if dones.any():
            term = {k: v.copy() for k, v in obs.items()}
            for i in np.flatnonzero(dones):
                infos[i]["terminal_observation"] = {k: v[i] for k, v in term.items()}
                self._reset_one(i)
            obs = self._obs()
        return obs, rew, dones, infos

    def close(self) -> None:
        pass

    def seed(self, seed: int | None = None) -> Sequence[None]:  # type: ignore[override]
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        return [None] * self.num_envs

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [getattr(self, attr_name)] * len(self._idx(indices))

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *args: Any, indices: Any = None, **kw: Any) -> list:
        return [getattr(self, method_name)(*args, **kw) for _ in self._idx(indices)]

    def env_is_wrapped(self, wrapper_class: Any, indices: Any = None) -> list[bool]:
        return [False] * len(self._idx(indices))

    def _idx(self, indices: Any) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int):
            return [indices]
        return list(indices)


def fake_env_factory(sim_cfg: Any, num_envs: int, reward: Any, seed: int) -> FakeCrowdVecEnv:
    """Picklable env factory for worker tests. The builtin reward name picks a behaviour:
    "crowdnav" normal; "crash" kills the worker; "hang" sleeps; "fail" raises a CandidateError
    from the reward after 50 calls."""
    import os
    import signal
    import time

    if reward == "crash":
        os.kill(os.getpid(), signal.SIGKILL)
    if reward == "hang":
        time.sleep(120)
    reward_fn = None
    if reward == "fail":
        from evonav.rewards.errors import CandidateError

        calls = {"n": 0}

        def reward_fn(state: dict) -> float:
            calls["n"] += 1
            if calls["n"] > 50:
                raise CandidateError("non_finite", "returned nan at step 13")
            return 0.0
    return FakeCrowdVecEnv(num_envs=num_envs, seed=seed % 10_000, horizon=20, reward_fn=reward_fn)
