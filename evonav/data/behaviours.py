"""Robot behaviours for the Stage I dataset: a spread that a ranking can tell apart.

Each behaviour is a batched :class:`evonav.sim.policies.RobotPolicy`; its per-env randomness comes
from ``world.policy_rngs[i]`` so a trajectory depends only on (scenario seed, behaviour).

=============  ==========================================================================
name           what it produces
=============  ==========================================================================
orca           the ORCA robot: mostly direct, efficient successes
social_force   the SF robot: successes, some collisions
direct         straight at the goal at full speed, blind to humans: collisions early or late,
               or a fast success
orca_noisy     ORCA with Gaussian command noise (std 0.4 m/s): a noisy good policy
sf_noisy       SF with command noise (std 0.4 m/s)
slow           ORCA at 35 % speed: slow progress, often a timeout
detour         ORCA through a waypoint 2.5-4.5 m to the side of the start-goal line: success
               after a detour
stall          ORCA that stops for 10-25 s somewhere along the way, then resumes
wander         a smoothly changing random heading at 0.3-0.8 m/s: wandering, timeouts
retreat        heads towards the goal, then turns back towards the start: negative progress
=============  ==========================================================================
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from evonav.sim.policies import NoisyPolicy, ORCAPolicy, RobotPolicy, ScaledPolicy, SocialForcePolicy
from evonav.sim.world import World


def _towards(pos: np.ndarray, target: np.ndarray, speed: float, dt: float) -> np.ndarray:
    """Velocity towards ``target`` at ``speed``, slowing so as not to overshoot in one step."""
    d = target - pos
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    return np.where(n > 1e-9, d / np.maximum(n, 1e-12) * np.minimum(speed, n / dt), 0.0)


class DirectPolicy:
    """Straight at the goal at v_max, ignoring humans."""

    name = "direct"

    def reset(self, world: World, env_ids: np.ndarray) -> None:
        return None

    def act(self, world: World) -> np.ndarray:
        cfg = world.config
        return _towards(world.robot_pos, world.robot_goal, cfg.robot_v_pref, cfg.dt)


class _WithGoal:
    """Runs ``base`` with a temporary goal per env (the world's goal is restored afterwards)."""

    def __init__(self, base: RobotPolicy):
        self.base = base

    def act_towards(self, world: World, goals: np.ndarray) -> np.ndarray:
        saved = world.robot_goal.copy()
        try:
            world.robot_goal[:] = goals
            return np.asarray(self.base.act(world), dtype=np.float64)
        finally:
            world.robot_goal[:] = saved


class DetourPolicy(_WithGoal):
    """ORCA through a lateral waypoint, then to the goal."""

    name = "detour"

    def __init__(self) -> None:
        super().__init__(ORCAPolicy())
        self.waypoint: np.ndarray | None = None
        self.passed: np.ndarray | None = None

    def reset(self, world: World, env_ids: np.ndarray) -> None:
        if self.waypoint is None or len(self.waypoint) != world.num_envs:
            self.waypoint = np.zeros((world.num_envs, 2))
            self.passed = np.zeros(world.num_envs, bool)
        for i in np.asarray(env_ids).tolist():
            rng = world.policy_rngs[i]
            s, g = world.robot_start[i], world.robot_goal[i]
            d = g - s
            normal = np.array([-d[1], d[0]]) / max(np.linalg.norm(d), 1e-9)
            side = 1.0 if rng.random() < 0.5 else -1.0
            frac = rng.uniform(0.3, 0.7)
            self.waypoint[i] = s + frac * d + side * rng.uniform(2.5, 4.5) * normal
            self.passed[i] = False
        self.base.reset(world, env_ids)

    def act(self, world: World) -> np.ndarray:
        near = np.linalg.norm(world.robot_pos - self.waypoint, axis=1) < 0.6
        self.passed |= near
        goals = np.where(self.passed[:, None], world.robot_goal, self.waypoint)
        return self.act_towards(world, goals)


class StallPolicy:
    """ORCA that stands still between two random times."""

    name = "stall"

    def __init__(self) -> None:
        self.base = ORCAPolicy()
        self.window: np.ndarray | None = None

    def reset(self, world: World, env_ids: np.ndarray) -> None:
        if self.window is None or len(self.window) != world.num_envs:
            self.window = np.zeros((world.num_envs, 2), np.int64)
        for i in np.asarray(env_ids).tolist():
            rng = world.policy_rngs[i]
            start = int(rng.integers(8, 40))
            self.window[i] = (start, start + int(rng.integers(40, 100)))
        self.base.reset(world, env_ids)

    def act(self, world: World) -> np.ndarray:
        a = np.asarray(self.base.act(world), dtype=np.float64)
        stop = (world.t >= self.window[:, 0]) & (world.t < self.window[:, 1])
        a[stop] = 0.0
        return a


class WanderPolicy:
    """A random walk with a smoothly drifting heading and speed."""

    name = "wander"

    def __init__(self) -> None:
        self.heading: np.ndarray | None = None
        self.speed: np.ndarray | None = None

    def reset(self, world: World, env_ids: np.ndarray) -> None:
        if self.heading is None or len(self.heading) != world.num_envs:
            self.heading = np.zeros(world.num_envs)
            self.speed = np.zeros(world.num_envs)
        for i in np.asarray(env_ids).tolist():
            rng = world.policy_rngs[i]
            self.heading[i] = rng.uniform(0, 2 * np.pi)
            self.speed[i] = rng.uniform(0.3, 0.8)

    def act(self, world: World) -> np.ndarray:
        for i in np.nonzero(world.active)[0].tolist():
            self.heading[i] += world.policy_rngs[i].normal(0.0, 0.35)
        a = self.speed[:, None] * np.stack([np.cos(self.heading), np.sin(self.heading)], axis=1)
        # stay inside the arena: turn back towards the centre when outside |x|,|y| > 7
        out = np.abs(world.robot_pos).max(axis=1) > 7.0
        if out.any():
            a[out] = _towards(world.robot_pos[out], np.zeros((int(out.sum()), 2)), 0.6,
                              world.config.dt)
        return a


class RetreatPolicy:
    """Towards the goal for a while, then back to the start (loses its progress)."""

    name = "retreat"

    def __init__(self) -> None:
        self.turn: np.ndarray | None = None

    def reset(self, world: World, env_ids: np.ndarray) -> None:
        if self.turn is None or len(self.turn) != world.num_envs:
            self.turn = np.zeros(world.num_envs, np.int64)
        for i in np.asarray(env_ids).tolist():
            self.turn[i] = int(world.policy_rngs[i].integers(12, 30))

    def act(self, world: World) -> np.ndarray:
        back = world.t >= self.turn
        target = np.where(back[:, None], world.robot_start, world.robot_goal)
        return _towards(world.robot_pos, target, 0.8, world.config.dt)


BEHAVIOURS: dict[str, Callable[[], RobotPolicy]] = {
    "orca": ORCAPolicy,
    "social_force": SocialForcePolicy,
    "direct": DirectPolicy,
    "orca_noisy": lambda: NoisyPolicy(ORCAPolicy(), 0.4),
    "sf_noisy": lambda: NoisyPolicy(SocialForcePolicy(), 0.4),
    "slow": lambda: ScaledPolicy(ORCAPolicy(), 0.35),
    "detour": DetourPolicy,
    "stall": StallPolicy,
    "wander": WanderPolicy,
    "retreat": RetreatPolicy,
}

DEFAULT_MIX = tuple(BEHAVIOURS)


def make_behaviour(name: str) -> RobotPolicy:
    try:
        return BEHAVIOURS[name]()
    except KeyError:
        raise ValueError(f"unknown behaviour {name!r}; choose from {sorted(BEHAVIOURS)}") from None
