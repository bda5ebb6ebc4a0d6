"""Per-step rewards inside the env: a small hook protocol, the built-in CrowdNav++ reward, and an
adapter for Python ``compute_reward(inst, traj)`` functions.

Timing convention (:mod:`evonav.rewards.interface`): the reward of the t-th action is evaluated on
the state *after* that action (CrowdNav++ evaluates it on the state before moving, so its rewards
lag ours by one step; see ``docs/fidelity.md`` (section 1)). The world has already decided termination
(:attr:`World.outcome`); a reward function only prices the step.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping, Protocol, runtime_checkable

import numpy as np
from numba import njit

from .world import COLLISION, RUNNING, SUCCESS, TIMEOUT, World


@runtime_checkable
class RewardFn(Protocol):
    """A per-step reward over a batch.

    ``__call__(world, env_ids) -> (len(env_ids),) float64`` is called once per step, after the
    world stepped, for the envs that just took an action. ``reset(world, env_ids)`` is called after
    those envs started a new episode (stateful rewards reset there).
    """

    def __call__(self, world: World, env_ids: np.ndarray) -> np.ndarray: ...

    def reset(self, world: World, env_ids: np.ndarray) -> None: ...


@njit(cache=True)
def _crowdnav_reward(env_ids, outcome, dmin, robot_pos, robot_goal, potential, visible, pred,
                     truth, use_future_danger, discomfort_dist, discomfort_factor, dt,
                     success_r, collision_r, potential_factor, future_radius, future_penalty,
                     out_r, out_danger, out_danger_dist):
    """Vectorised CrowdNav++ reward (crowdnav.md 2.1) for ``env_ids``; updates ``potential``."""
    h = pred.shape[1]
    k_n = pred.shape[2]
    fr2 = future_radius * future_radius
    for n in range(env_ids.shape[0]):
        b = env_ids[n]
        rx = robot_pos[b, 0]
        ry = robot_pos[b, 1]
        # future-intrusion term: worst single -20 / 2^(k+1) over visible humans' predictions
        fut = 0.0
        for k in range(k_n):
            pen = future_penalty / 2.0 ** (k + 2)
            if pen >= fut:
                continue
            for i in range(h):
                if not visible[b, i]:
                    continue
                dx = pred[b, i, k, 0] - rx
                dy = pred[b, i, k, 1] - ry
                if dx * dx + dy * dy < fr2:
                    fut = pen
                    break
        danger = False
        ddist = 0.0
        if use_future_danger:
            best = np.inf
            for i in range(h):
                if not visible[b, i]:
                    continue
                for k in range(k_n):
                    dx = truth[b, i, k, 0] - rx
                    dy = truth[b, i, k, 1] - ry
                    d = np.sqrt(dx * dx + dy * dy)
                    if d < future_radius and d < best:
                        best = d
            if best < np.inf:
                danger = True
                ddist = best
        else:
            danger = dmin[b] < discomfort_dist
            ddist = dmin[b]
        o = outcome[b]
        if o == TIMEOUT:
            r = 0.0
            danger = False
        elif o == COLLISION:
            r = collision_r
            danger = False
        elif o == SUCCESS:
            r = success_r
            danger = False
        elif danger:
            r = (dmin[b] - discomfort_dist) * discomfort_factor * dt
        else:
            gx = rx - robot_goal[b, 0]
            gy = ry - robot_goal[b, 1]
            cur = -np.sqrt(gx * gx + gy * gy)
            r = potential_factor * (cur - potential[b])
            potential[b] = cur
        out_r[n] = r + fut
        out_danger[n] = danger
        out_danger_dist[n] = ddist if danger else 0.0


class CrowdNavReward:
    """CrowdNav++'s reward, vectorised (``crowd_sim_var_num.calc_reward`` + the future term of
    ``crowd_sim_pred``). Constants come from the world's :class:`SimConfig`.

    Priority chain on the post-action state: timeout 0; collision -20; success +10; danger
    ``(dmin - 0.25) * 10 * dt`` (train: dmin < 0.25; ``danger_zone='future'``: a true future
    position within 0.6 m centre to centre, potential not updated); otherwise potential shaping
    ``2 * (-||x - g|| - potential)``, potential <- -||x - g||. Plus, on every step, the worst
    future-intrusion penalty ``-20 / 2^(k+1)`` over visible humans whose predicted position k steps
    ahead is within 0.6 m of the robot.

    After each call, ``last_danger`` (B,) bool and ``last_danger_dist`` (B,) hold the Danger info.

    ``future_term=False`` drops the future-intrusion term: the reward of CrowdNav++'s
    ``CrowdSimVarNum-v0`` env, which DS-RNN (``srnn``) is trained with there (crowdnav.md 2.2).
    """

    def __init__(self, future_term: bool = True) -> None:
        self.future_term = bool(future_term)
        self._potential: np.ndarray | None = None
        self.last_danger: np.ndarray | None = None
        self.last_danger_dist: np.ndarray | None = None

    def _ensure(self, world: World) -> None:
        if self._potential is None or self._potential.shape[0] != world.num_envs:
            self._potential = np.zeros(world.num_envs)
            self.last_danger = np.zeros(world.num_envs, bool)
            self.last_danger_dist = np.zeros(world.num_envs)

    def reset(self, world: World, env_ids: np.ndarray) -> None:
        """Potential <- -||start - goal|| for the envs that were reset."""
        self._ensure(world)
        ids = np.asarray(env_ids, dtype=np.int64)
        d = world.robot_pos[ids] - world.robot_goal[ids]
        self._potential[ids] = -np.hypot(d[:, 0], d[:, 1])

    def __call__(self, world: World, env_ids: np.ndarray) -> np.ndarray:
        self._ensure(world)
        cfg = world.config
        ids = np.ascontiguousarray(env_ids, dtype=np.int64)
        n = ids.size
        r = np.empty(n)
        dang = np.empty(n, np.bool_)
        ddist = np.empty(n)
        use_future = cfg.danger_zone == "future"
        truth = world.truth if world.truth is not None else world.pred
        _crowdnav_reward(ids, world.outcome, world.dmin, world.robot_pos, world.robot_goal,
                         self._potential, world.visible, world.pred, truth, use_future,
                         float(cfg.discomfort_dist), float(cfg.discomfort_penalty_factor),
                         float(cfg.dt), float(cfg.reward_success), float(cfg.reward_collision),
                         float(cfg.potential_factor), float(cfg.future_radius),
                         float(cfg.future_penalty) if self.future_term else 0.0, r, dang, ddist)
        self.last_danger[ids] = dang
        self.last_danger_dist[ids] = ddist
        return r


class PythonReward:
    """Adapter for a per-env Python reward ``fn(inst, traj) -> float``.

    For every env that just stepped it builds ``inst = world.inst(i)`` and ``traj =
    world.traj(i)`` (read-only views of the world's buffers, no copies) and calls ``fn``. A result
    that is not a finite real number raises ``ValueError`` naming the env, step and value (wrap
    ``fn`` yourself to substitute a value instead).

    A ``fn`` with a callable attribute ``call_owned`` (the reward runtime's guard, which must
    never hand a candidate the world's own arrays) is instead called as
    ``fn.call_owned(world.inst(i, copy=True), world.traj(i, copy=True))``: the state is copied
    once here rather than viewed here and copied again inside ``fn``.

    Args:
        fn: the reward function.
        name: label for error messages.
    """

    def __init__(self, fn: Callable[[Mapping[str, Any], np.ndarray], float], name: str = "") -> None:
        if not callable(fn):
            raise TypeError(f"fn must be callable, got {type(fn).__name__}")
        self.fn = fn
        self.name = name or getattr(fn, "__name__", "reward")
        owned = getattr(fn, "call_owned", None)
        self._owned = owned if callable(owned) else None

    def reset(self, world: World, env_ids: np.ndarray) -> None:
        return None

    def __call__(self, world: World, env_ids: np.ndarray) -> np.ndarray:
        ids = np.asarray(env_ids, dtype=np.int64)
        out = np.empty(ids.size)
        owned = self._owned
        for n, b in enumerate(ids.tolist()):
            if owned is not None:
                v = owned(world.inst(b, copy=True), world.traj(b, copy=True))
            else:
                v = self.fn(world.inst(b), world.traj(b))
            try:
                fv = float(v)
            except (TypeError, ValueError):
                raise ValueError(f"reward {self.name!r} returned {type(v).__name__} {v!r} for env "
                                 f"{b} at step {int(world.t[b])}; expected a float") from None
            if not np.isfinite(fv):
                raise ValueError(f"reward {self.name!r} returned non-finite {fv!r} for env {b} "
                                 f"at step {int(world.t[b])}")
            out[n] = fv
        return out


def make_reward(reward: RewardFn | Callable | str | None) -> RewardFn:
    """Normalise a reward argument: None or "crowdnav" -> :class:`CrowdNavReward`;
    "crowdnav_nopred" -> the same without the future term (DS-RNN's reward); a
    :class:`RewardFn` is used as is; any other callable is taken as ``compute_reward(inst, traj)``
    and wrapped in :class:`PythonReward`."""
    if reward is None or (isinstance(reward, str) and reward == "crowdnav"):
        return CrowdNavReward()
    if isinstance(reward, str) and reward == "crowdnav_nopred":
        return CrowdNavReward(future_term=False)
    if isinstance(reward, str):
        raise ValueError(f"unknown reward {reward!r}; use 'crowdnav', 'crowdnav_nopred', a "
                         "RewardFn or a callable")
    if isinstance(reward, (CrowdNavReward, PythonReward)):
        return reward
    if hasattr(reward, "reset") and callable(reward):
        return reward  # a user RewardFn
    if callable(reward):
        return PythonReward(reward)
    raise TypeError(f"reward must be None, 'crowdnav', a RewardFn or a callable, got {reward!r}")


__all__ = ["RewardFn", "CrowdNavReward", "PythonReward", "make_reward", "RUNNING"]
