"""CrowdNav++ circle-crossing scenarios, drawn from one random stream per episode.

Every random number of an episode (robot start/goal, initial humans, mid-episode goal changes and
end-goal respawns) comes from that episode's own stream, drawn in CrowdNav++'s order
(``crowd_sim_var_num.py`` / ``crowd_sim.py``). An episode therefore depends only on its seed,
never on its batch position or on other envs.

The stream is numpy's legacy Mersenne Twister seeded like ``np.random.seed(seed)`` (CrowdNav++'s
randomness lives in that global stream). Every draw CrowdNav++ makes is a uniform double
(``uniform(lo, hi) = lo + (hi - lo) * u``, ``random() = u``), so :class:`EpisodeStream` hands out
the same doubles from a pre-drawn buffer, and the rejection loops run in numba on that buffer.
The initial scene is the one CrowdNav++ builds after ``np.random.seed(seed)`` (by code reading;
not run against CrowdNav++ itself).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from .config import SimConfig

_CHUNK = 512


class ScenarioError(RuntimeError):
    """Raised when rejection sampling cannot place a human (the arena is too crowded)."""


class EpisodeStream:
    """The uniform doubles of one episode, in order (legacy ``RandomState(seed)`` stream).

    Reuse one object per env slot and call :meth:`seed` per episode (re-seeding costs ~2 us,
    constructing a ``RandomState`` ~150 us).
    """

    def __init__(self, seed: int | None = None) -> None:
        self._rs = np.random.RandomState(0)
        self.buf = np.empty(0)
        self.pos = 0
        if seed is not None:
            self.seed(seed)

    def seed(self, seed: int) -> "EpisodeStream":
        seed = int(seed)
        if not 0 <= seed < 2**32:
            raise ValueError(f"episode seed must be in [0, 2**32), got {seed}")
        self._rs.seed(seed)
        self.buf = self._rs.random_sample(_CHUNK)
        self.pos = 0
        return self

    def grow(self, n: int = _CHUNK) -> None:
        """Append at least ``n`` more doubles (the unread part is kept)."""
        self.buf = np.concatenate([self.buf[self.pos:], self._rs.random_sample(max(n, _CHUNK))])
        self.pos = 0

    def next(self) -> float:
        """The next double in [0, 1)."""
        if self.pos >= self.buf.shape[0]:
            self.grow()
        v = self.buf[self.pos]
        self.pos += 1
        return float(v)

    def uniform(self, lo: float, hi: float) -> float:
        """``np.random.uniform(lo, hi)``: lo + (hi - lo) * u."""
        return lo + (hi - lo) * self.next()


@dataclass
class NewHuman:
    """A freshly generated circle-crossing human (CrowdNav++ ``generate_circle_crossing_human``).

    Attributes: pos, goal (2,) m; radius m; v_pref m/s; neighbor_dist_draw: the U(5, 10) draw its
    constructor makes when attributes are randomised (None otherwise).
    """

    pos: np.ndarray
    goal: np.ndarray
    radius: float
    v_pref: float
    neighbor_dist_draw: float | None


def episode_rng(seed: int) -> EpisodeStream:
    """The random stream of the episode with this seed (0 <= seed < 2**32)."""
    return EpisodeStream(seed)


def sample_robot(rng: EpisodeStream, cfg: SimConfig) -> tuple[np.ndarray, np.ndarray]:
    """Robot start and goal ~ U(-a, a)^2 each (px, py, gx, gy), redrawn until
    ``||start - goal|| >= 8``. Returns (start (2,), goal (2,)) in metres."""
    a = cfg.arena_size
    for _ in range(cfg.max_spawn_tries):
        px, py, gx, gy = (rng.uniform(-a, a) for _ in range(4))
        if math.hypot(px - gx, py - gy) >= cfg.min_start_goal_dist:
            return np.array([px, py]), np.array([gx, gy])
    raise ScenarioError("could not place the robot start/goal")


@njit(cache=True)
def _clear(x, y, r, robot_pos, robot_goal, robot_radius, pos, goal, radius, n, margin, skip):
    """True if (x, y) is at least r + r_other + margin from every agent's position and goal
    (robot and the first ``n`` humans except ``skip``)."""
    md = r + robot_radius + margin
    if math.hypot(x - robot_pos[0], y - robot_pos[1]) < md:
        return False
    if math.hypot(x - robot_goal[0], y - robot_goal[1]) < md:
        return False
    for j in range(n):
        if j == skip:
            continue
        md = r + radius[j] + margin
        if math.hypot(x - pos[j, 0], y - pos[j, 1]) < md:
            return False
        if math.hypot(x - goal[j, 0], y - goal[j, 1]) < md:
            return False
    return True


@njit(cache=True)
def _circle_point(buf, start, r, rc, spawn, noise, robot_pos, robot_goal, robot_radius, pos,
                  goal, radius, n, margin, skip, max_tries):
    """Rejection-sample a point near the circle from ``buf[start:]``.

    spawn: x = rc cos(2 pi u1) + noise * u2 (one-sided, y likewise with u3); else (goal change)
    x = rc cos(2 pi u1) + (u2 - 0.5) * noise. Returns (next index, x, y, status) with status 1 =
    found, 0 = max_tries exhausted, -1 = buffer too short (caller grows it and retries)."""
    p = start
    for _ in range(max_tries):
        if p + 3 > buf.shape[0]:
            return start, 0.0, 0.0, -1
        angle = buf[p] * math.pi * 2
        if spawn:
            nx = buf[p + 1] * noise
            ny = buf[p + 2] * noise
        else:
            nx = (buf[p + 1] - 0.5) * noise
            ny = (buf[p + 2] - 0.5) * noise
        p += 3
        x = rc * math.cos(angle) + nx
        y = rc * math.sin(angle) + ny
        if _clear(x, y, r, robot_pos, robot_goal, robot_radius, pos, goal, radius, n, margin, skip):
            return p, x, y, 1
    return p, 0.0, 0.0, 0


def _point(rng: EpisodeStream, cfg: SimConfig, r: float, spawn: bool, noise: float,
           robot_pos, robot_goal, pos, goal, radius, n: int, skip: int) -> tuple[float, float]:
    while True:
        p, x, y, st = _circle_point(rng.buf, rng.pos, r, cfg.circle_radius, spawn, noise,
                                    robot_pos, robot_goal, cfg.robot_radius, pos, goal, radius,
                                    n, cfg.discomfort_dist, skip, cfg.max_spawn_tries)
        if st == -1:
            rng.grow(3 * cfg.max_spawn_tries if rng.buf.shape[0] > 8 * _CHUNK else 4 * _CHUNK)
            continue
        rng.pos = p
        if st == 0:
            raise ScenarioError(f"could not place a point after {cfg.max_spawn_tries} tries")
        return x, y


def sample_human(rng: EpisodeStream, cfg: SimConfig, robot_pos: np.ndarray,
                 robot_goal: np.ndarray, pos: np.ndarray, goal: np.ndarray,
                 radius: np.ndarray) -> NewHuman:
    """A new circle-crossing human, rejected against the robot and the humans given.

    Draw order as CrowdNav++: [neighbor_dist U(5,10), v_pref, radius] when randomised, then per try
    angle U(0,2pi), x-noise U(0,1)*2, y-noise U(0,1)*2 (one-sided). Start = R(cos, sin) + noise,
    goal = -start. ``pos, goal`` (n, 2), ``radius`` (n,) are the humans to keep clear of (for a
    respawn CrowdNav++ includes the human being replaced).
    """
    nd = None
    if cfg.randomize_attributes:
        nd = rng.uniform(*cfg.orca_neighbor_dist_range)
        v_pref = rng.uniform(*cfg.human_v_pref_range)
        r = rng.uniform(*cfg.human_radius_range)
    else:
        v_pref = cfg.human_v_pref
        r = cfg.human_radius
    x, y = _point(rng, cfg, r, True, cfg.spawn_noise, robot_pos, robot_goal, pos, goal, radius,
                  pos.shape[0], -1)
    return NewHuman(np.array([x, y]), np.array([-x, -y]), r, v_pref, nd)


def sample_new_goal(rng: EpisodeStream, cfg: SimConfig, i: int, robot_pos: np.ndarray,
                    robot_goal: np.ndarray, pos: np.ndarray, goal: np.ndarray,
                    radius: np.ndarray, v_pref: np.ndarray) -> np.ndarray:
    """A random new goal for human ``i`` (CrowdNav++ ``update_human_goals_randomly``).

    Per try: angle U(0,2pi), noise (U-0.5)*v_pref in x and y, goal = R(cos, sin) + noise; rejected
    if within r_i + r_other + discomfort_dist of the robot's or another human's position or goal.
    Returns the goal (2,)."""
    vp = 1.0 if v_pref[i] == 0 else float(v_pref[i])
    x, y = _point(rng, cfg, float(radius[i]), False, vp, robot_pos, robot_goal, pos, goal, radius,
                  pos.shape[0], i)
    return np.array([x, y])


@njit(cache=True)
def _goal_changes(buf, start, chance, rc, robot_pos, robot_goal, robot_radius, pos, goal, radius,
                  v_pref, margin, max_tries, changed):
    """All goal changes of one env on ``goal`` (a scratch copy). Returns (next index, number
    changed, status) with status as in :func:`_circle_point`."""
    p = start
    m = 0
    h = pos.shape[0]
    for i in range(h):
        if v_pref[i] == 0:
            continue
        if p + 1 > buf.shape[0]:
            return start, 0, -1
        u = buf[p]
        p += 1
        if u <= chance:
            p2, x, y, st = _circle_point(buf, p, radius[i], rc, False, v_pref[i], robot_pos,
                                         robot_goal, robot_radius, pos, goal, radius, h, margin,
                                         i, max_tries)
            if st != 1:
                return start if st == -1 else p2, 0, st
            p = p2
            goal[i, 0] = x
            goal[i, 1] = y
            changed[m] = i
            m += 1
    return p, m, 1


def goal_changes(rng: EpisodeStream, cfg: SimConfig, robot_pos: np.ndarray,
                 robot_goal: np.ndarray, pos: np.ndarray, goal: np.ndarray, radius: np.ndarray,
                 v_pref: np.ndarray) -> list[int]:
    """Random goal changes of one env, in place on ``goal`` (H, 2): each human in index order
    changes its goal with chance ``goal_change_chance`` (one draw each), the new goal drawn as in
    :func:`sample_new_goal`. Returns the indices that changed."""
    changed = np.empty(pos.shape[0], np.int64)
    while True:
        g = goal.copy()
        p, m, st = _goal_changes(rng.buf, rng.pos, cfg.goal_change_chance, cfg.circle_radius,
                                 robot_pos, robot_goal, cfg.robot_radius, pos, g, radius, v_pref,
                                 cfg.discomfort_dist, cfg.max_spawn_tries, changed)
        if st == -1:
            rng.grow(max(4 * _CHUNK, 2 * rng.buf.shape[0]))
            continue
        if st == 0:
            raise ScenarioError(f"could not place a new goal after {cfg.max_spawn_tries} tries")
        rng.pos = p
        goal[:] = g
        return changed[:m].tolist()


@dataclass
class InitialScene:
    """The state at reset of one episode. Arrays: robot_start/goal (2,); human pos/goal (H, 2);
    radius, v_pref (H,); nd_draws (H,) neighbor-distance draws (NaN when not randomised)."""

    robot_start: np.ndarray
    robot_goal: np.ndarray
    pos: np.ndarray
    goal: np.ndarray
    radius: np.ndarray
    v_pref: np.ndarray
    nd_draws: np.ndarray


def initial_scene(rng: EpisodeStream, cfg: SimConfig) -> InitialScene:
    """Robot, then ``cfg.human_num`` humans one after the other (each rejected against the robot
    and the humans generated before it)."""
    start, rgoal = sample_robot(rng, cfg)
    h = cfg.human_num
    pos = np.zeros((h, 2))
    goal = np.zeros((h, 2))
    radius = np.zeros(h)
    v_pref = np.zeros(h)
    nd = np.full(h, np.nan)
    ndr, vpr, rr = cfg.orca_neighbor_dist_range, cfg.human_v_pref_range, cfg.human_radius_range
    while True:
        p, st = _initial_humans(rng.buf, rng.pos, bool(cfg.randomize_attributes), ndr[0],
                                ndr[1] - ndr[0], vpr[0], vpr[1] - vpr[0], rr[0], rr[1] - rr[0],
                                float(cfg.human_v_pref), float(cfg.human_radius),
                                cfg.circle_radius, cfg.spawn_noise, start, rgoal,
                                cfg.robot_radius, cfg.discomfort_dist, cfg.max_spawn_tries,
                                pos, goal, radius, v_pref, nd)
        if st == -1:
            rng.grow(max(4 * _CHUNK, 2 * rng.buf.shape[0]))
            continue
        if st == 0:
            raise ScenarioError(f"could not place a human after {cfg.max_spawn_tries} tries")
        rng.pos = p
        return InitialScene(start, rgoal, pos, goal, radius, v_pref, nd)


@njit(cache=True)
def _initial_humans(buf, start, randomize, nd_lo, nd_rng, vp_lo, vp_rng, r_lo, r_rng, vp_fixed,
                    r_fixed, rc, noise, robot_pos, robot_goal, robot_radius, margin, max_tries,
                    pos, goal, radius, v_pref, nd):
    """The initial humans one after the other (attributes, then rejection tries), written into
    the output arrays. Returns (next index, status) with status as in :func:`_circle_point`."""
    p = start
    for i in range(pos.shape[0]):
        if randomize:
            if p + 3 > buf.shape[0]:
                return start, -1
            nd[i] = nd_lo + nd_rng * buf[p]
            v_pref[i] = vp_lo + vp_rng * buf[p + 1]
            radius[i] = r_lo + r_rng * buf[p + 2]
            p += 3
        else:
            v_pref[i] = vp_fixed
            radius[i] = r_fixed
        p2, x, y, st = _circle_point(buf, p, radius[i], rc, True, noise, robot_pos, robot_goal,
                                     robot_radius, pos, goal, radius, i, margin, -1, max_tries)
        if st != 1:
            return (start if st == -1 else p2), st
        p = p2
        pos[i, 0] = x
        pos[i, 1] = y
        goal[i, 0] = -x
        goal[i, 1] = -y
    return p, 1
