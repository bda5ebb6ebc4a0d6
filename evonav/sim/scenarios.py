"""CrowdNav++ circle-crossing scenarios, drawn from one random stream per episode.

Every random number of an episode (robot start/goal, initial humans, mid-episode goal changes and
end-goal respawns) comes from that episode's own ``numpy.random.RandomState(seed)``, drawn in
CrowdNav++'s order (``crowd_sim_var_num.py`` / ``crowd_sim.py``): so an episode depends only on its
seed, never on its batch position or on other envs, and the initial scene is the one CrowdNav++
draws after ``np.random.seed(seed)`` (its randomness also lives in numpy's legacy global stream).

The functions here are plain per-episode Python (they run once per reset, every 20 steps and on the
rare respawn); the per-step physics lives in :mod:`evonav.sim.world`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from .config import SimConfig


class ScenarioError(RuntimeError):
    """Raised when rejection sampling cannot place a human (the arena is too crowded)."""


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


def episode_rng(seed: int) -> np.random.RandomState:
    """The random stream of the episode with this seed (0 <= seed < 2**32)."""
    seed = int(seed)
    if not 0 <= seed < 2**32:
        raise ValueError(f"episode seed must be in [0, 2**32), got {seed}")
    return np.random.RandomState(seed)


def sample_robot(rng: np.random.RandomState, cfg: SimConfig) -> tuple[np.ndarray, np.ndarray]:
    """Robot start and goal ~ U(-a, a)^2 each, redrawn until ``||start - goal|| >= 8``.

    Returns (start (2,), goal (2,)) in metres."""
    a = cfg.arena_size
    for _ in range(cfg.max_spawn_tries):
        px, py, gx, gy = rng.uniform(-a, a, 4)
        if math.hypot(px - gx, py - gy) >= cfg.min_start_goal_dist:
            return np.array([px, py]), np.array([gx, gy])
    raise ScenarioError("could not place the robot start/goal")


@njit(cache=True)
def _clear(x, y, r, robot_pos, robot_goal, robot_radius, pos, goal, radius, margin, skip):
    """True if (x, y) is at least r + r_other + margin from every agent's position and goal."""
    md = r + robot_radius + margin
    if math.hypot(x - robot_pos[0], y - robot_pos[1]) < md:
        return False
    if math.hypot(x - robot_goal[0], y - robot_goal[1]) < md:
        return False
    for j in range(pos.shape[0]):
        if j == skip:
            continue
        md = r + radius[j] + margin
        if math.hypot(x - pos[j, 0], y - pos[j, 1]) < md:
            return False
        if math.hypot(x - goal[j, 0], y - goal[j, 1]) < md:
            return False
    return True


def sample_human(rng: np.random.RandomState, cfg: SimConfig, robot_pos: np.ndarray,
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
        nd = float(rng.uniform(*cfg.orca_neighbor_dist_range))
        v_pref = float(rng.uniform(*cfg.human_v_pref_range))
        r = float(rng.uniform(*cfg.human_radius_range))
    else:
        v_pref = cfg.human_v_pref
        r = cfg.human_radius
    rc = cfg.circle_radius
    for _ in range(cfg.max_spawn_tries):
        angle = rng.random_sample() * math.pi * 2
        nx = rng.uniform(0, 1) * cfg.spawn_noise
        ny = rng.uniform(0, 1) * cfg.spawn_noise
        x = rc * math.cos(angle) + nx
        y = rc * math.sin(angle) + ny
        if _clear(x, y, r, robot_pos, robot_goal, cfg.robot_radius, pos, goal, radius,
                  cfg.discomfort_dist, -1):
            return NewHuman(np.array([x, y]), np.array([-x, -y]), r, v_pref, nd)
    raise ScenarioError(f"could not place a human after {cfg.max_spawn_tries} tries")


def sample_new_goal(rng: np.random.RandomState, cfg: SimConfig, i: int, robot_pos: np.ndarray,
                    robot_goal: np.ndarray, pos: np.ndarray, goal: np.ndarray,
                    radius: np.ndarray, v_pref: np.ndarray) -> np.ndarray:
    """A random new goal for human ``i`` (CrowdNav++ ``update_human_goals_randomly``).

    Per try: angle U(0,2pi), noise (U-0.5)*v_pref in x and y, goal = R(cos, sin) + noise; rejected
    if within r_i + r_other + discomfort_dist of the robot's or another human's position or goal.
    Returns the goal (2,)."""
    vp = 1.0 if v_pref[i] == 0 else float(v_pref[i])
    rc = cfg.circle_radius
    for _ in range(cfg.max_spawn_tries):
        angle = rng.random_sample() * math.pi * 2
        gxn = (rng.random_sample() - 0.5) * vp
        gyn = (rng.random_sample() - 0.5) * vp
        gx = rc * math.cos(angle) + gxn
        gy = rc * math.sin(angle) + gyn
        if _clear(gx, gy, float(radius[i]), robot_pos, robot_goal, cfg.robot_radius, pos, goal,
                  radius, cfg.discomfort_dist, skip=i):
            return np.array([gx, gy])
    raise ScenarioError(f"could not place a new goal for human {i}")


def goal_changes(rng: np.random.RandomState, cfg: SimConfig, robot_pos: np.ndarray,
                 robot_goal: np.ndarray, pos: np.ndarray, goal: np.ndarray, radius: np.ndarray,
                 v_pref: np.ndarray) -> list[int]:
    """Random goal changes of one env, in place on ``goal`` (H, 2): each human in index order
    changes its goal with chance ``goal_change_chance``. Returns the indices that changed."""
    changed = []
    for i in range(pos.shape[0]):
        if v_pref[i] == 0:
            continue
        if rng.random_sample() <= cfg.goal_change_chance:
            goal[i] = sample_new_goal(rng, cfg, i, robot_pos, robot_goal, pos, goal, radius, v_pref)
            changed.append(i)
    return changed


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


def initial_scene(rng: np.random.RandomState, cfg: SimConfig) -> InitialScene:
    """Robot, then ``cfg.human_num`` humans one after the other (each rejected against the robot
    and the humans generated before it)."""
    start, rgoal = sample_robot(rng, cfg)
    h = cfg.human_num
    pos = np.zeros((h, 2))
    goal = np.zeros((h, 2))
    radius = np.zeros(h)
    v_pref = np.zeros(h)
    nd = np.full(h, np.nan)
    for i in range(h):
        nh = sample_human(rng, cfg, start, rgoal, pos[:i], goal[:i], radius[:i])
        pos[i], goal[i], radius[i], v_pref[i] = nh.pos, nh.goal, nh.radius, nh.v_pref
        if nh.neighbor_dist_draw is not None:
            nd[i] = nh.neighbor_dist_draw
    return InitialScene(start, rgoal, pos, goal, radius, v_pref, nd)
