"""ORCA (optimal reciprocal collision avoidance) for a batch of crowds, in numba.

This is an independent float64 implementation of the agent-agent part of RVO2's
``Agent::computeNewVelocity``: one ORCA half-plane per neighbour (cut-off circle, left/right leg,
or the collision case that uses the simulation time step), followed by the incremental 2-D
linear program (``linearProgram1/2``) and, when that is infeasible, the "least violation" program
``linearProgram3``; that per-agent solver is :func:`evonav.sim.orca_lp.orca_velocity`. This module
selects each agent's neighbours and steps or rolls out whole crowds. The LP is order dependent, so
neighbours are visited in RVO2's order: the ``max_neighbors`` closest agents with centre distance
strictly below ``neighbor_dist``, sorted by squared distance (ties by index).

CrowdNav++ semantics (see ``docs/fidelity.md`` (section 1)): every human runs its own ORCA step, seeing the
other humans with their current velocities; the robot is invisible to humans. Radii passed here are
the ORCA radii (``r + 0.01 + safety_space``), already padded by the caller. ``seen_radius[b, i, j]``
is the radius human ``i`` believes human ``j`` has (CrowdNav++ keeps a stale radius after a
respawn; the world maintains that matrix).

Shapes: B envs, H humans (slots), K prediction steps. Units: metres, seconds, m/s.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# the per-agent solver lives in orca_lp; its names stay importable from here (the old path)
from .orca_lp import RVO_EPSILON, _det, _lp1, _lp2, _lp3, orca_velocity  # noqa: F401


@njit(cache=True, inline="always")
def pref_velocity(px, py, gx, gy):
    """CrowdNav++'s preferred velocity: unit vector to the goal if farther than 1 m, else the raw
    goal vector (so the preferred speed is 1 m/s, not v_pref; ORCA caps it at v_pref)."""
    vx = gx - px
    vy = gy - py
    d = math.sqrt(vx * vx + vy * vy)
    if d > 1.0:
        return vx / d, vy / d
    return vx, vy


@njit(cache=True, inline="always")
def _insert_neighbor(d, j, n, range_sq, max_nb, cand_d, cand_j):
    """Insert candidate ``j`` at squared distance ``d`` into the ascending neighbour list
    (``cand_d``/``cand_j``, ``n`` entries, at most ``max_nb``), as RVO2's kd-tree query does:
    strictly smaller moves up, so equal distances keep index order; once the list is full the
    query range shrinks to its farthest entry. Returns the new (n, range_sq)."""
    k = n
    while k > 0 and d < cand_d[k - 1]:
        if k < max_nb:
            cand_d[k] = cand_d[k - 1]
            cand_j[k] = cand_j[k - 1]
        k -= 1
    if k < max_nb:
        cand_d[k] = d
        cand_j[k] = j
        if n < max_nb:
            n += 1
        if n == max_nb:
            range_sq = cand_d[n - 1]
    return n, range_sq


@njit(cache=True)
def _select_neighbors(pos_b, i, h, range_sq, max_nb, cand_d, cand_j):
    """Indices of human ``i``'s neighbours in RVO2 order: the ``max_nb`` closest with squared
    centre distance < ``range_sq``, ascending (stable by index). Returns the count."""
    n = 0
    sx = pos_b[i, 0]
    sy = pos_b[i, 1]
    for j in range(h):
        if j == i:
            continue
        ddx = pos_b[j, 0] - sx
        ddy = pos_b[j, 1] - sy
        d = ddx * ddx + ddy * ddy
        if d < range_sq:
            n, range_sq = _insert_neighbor(d, j, n, range_sq, max_nb, cand_d, cand_j)
    return n


@njit(cache=True)
def orca_step_batch(pos, vel, self_radius, seen_radius, max_speed, goal, neighbor_dist,
                    max_neighbors, time_horizon, dt, active, out_vel):
    """New velocities of all humans of all active envs (one ORCA step, nobody moves).

    Args:
        pos, vel: (B, H, 2) positions (m) and current velocities (m/s).
        self_radius: (B, H) each human's own ORCA radius (m).
        seen_radius: (B, H, H) ``[b, i, j]`` = ORCA radius human i uses for human j (m).
        max_speed: (B, H) each human's max speed (its v_pref, m/s).
        goal: (B, H, 2) goals (m).
        neighbor_dist: (B, H) each human's neighbour range (m, centre to centre).
        max_neighbors: int, neighbours considered (H - 1 in CrowdNav++).
        time_horizon, dt: ORCA time horizon and step (s).
        active: (B,) bool; inactive envs are left untouched in ``out_vel``.
        out_vel: (B, H, 2) output new velocities (m/s).
    """
    b_n, h, _ = pos.shape
    mn = max(1, min(max_neighbors, h - 1))
    cand_d = np.empty(mn + 1)
    cand_j = np.empty(mn + 1, np.int64)
    ox = np.empty(mn)
    oy = np.empty(mn)
    ovx = np.empty(mn)
    ovy = np.empty(mn)
    orad = np.empty(mn)
    px = np.empty(mn)
    py = np.empty(mn)
    dx = np.empty(mn)
    dy = np.empty(mn)
    qpx = np.empty(mn)
    qpy = np.empty(mn)
    qdx = np.empty(mn)
    qdy = np.empty(mn)
    for b in range(b_n):
        if not active[b]:
            continue
        pb = pos[b]
        for i in range(h):
            nd = neighbor_dist[b, i]
            n = 0
            if max_neighbors > 0:
                n = _select_neighbors(pb, i, h, nd * nd, mn, cand_d, cand_j)
            for k in range(n):
                j = cand_j[k]
                ox[k] = pb[j, 0]
                oy[k] = pb[j, 1]
                ovx[k] = vel[b, j, 0]
                ovy[k] = vel[b, j, 1]
                orad[k] = seen_radius[b, i, j]
            prx, pry = pref_velocity(pb[i, 0], pb[i, 1], goal[b, i, 0], goal[b, i, 1])
            vx, vy = orca_velocity(pb[i, 0], pb[i, 1], vel[b, i, 0], vel[b, i, 1],
                                   self_radius[b, i], max_speed[b, i], prx, pry,
                                   ox, oy, ovx, ovy, orad, n, time_horizon, dt,
                                   px, py, dx, dy, qpx, qpy, qdx, qdy)
            out_vel[b, i, 0] = vx
            out_vel[b, i, 1] = vy


@njit(cache=True)
def orca_rollout_batch(pos, vel, self_radius, seen_radius, max_speed, goal, neighbor_dist,
                       max_neighbors, time_horizon, dt, active, steps, out_pos, out_first_vel,
                       out_vel=None):
    """Roll the crowd forward ``steps`` ORCA steps (goals fixed, robot invisible).

    Args: as :func:`orca_step_batch`; ``steps`` = K.
    Outputs: ``out_pos`` (B, H, K, 2) positions 1..K steps ahead; ``out_first_vel`` (B, H, 2) the
    velocities of the first step (equal to what :func:`orca_step_batch` returns for this state);
    ``out_vel`` (optional, (B, H, K, 2)) the velocities of every step (what
    :func:`orca_rollout_advance` continues from).
    """
    b_n, h, _ = pos.shape
    p = pos.copy()
    v = vel.copy()
    nv = np.zeros_like(vel)
    for k in range(steps):
        orca_step_batch(p, v, self_radius, seen_radius, max_speed, goal, neighbor_dist,
                        max_neighbors, time_horizon, dt, active, nv)
        for b in range(b_n):
            if not active[b]:
                continue
            for i in range(h):
                v[b, i, 0] = nv[b, i, 0]
                v[b, i, 1] = nv[b, i, 1]
                p[b, i, 0] += nv[b, i, 0] * dt
                p[b, i, 1] += nv[b, i, 1] * dt
                out_pos[b, i, k, 0] = p[b, i, 0]
                out_pos[b, i, k, 1] = p[b, i, 1]
                if out_vel is not None:
                    out_vel[b, i, k, 0] = nv[b, i, 0]
                    out_vel[b, i, k, 1] = nv[b, i, 1]
                if k == 0:
                    out_first_vel[b, i, 0] = nv[b, i, 0]
                    out_first_vel[b, i, 1] = nv[b, i, 1]


@njit(cache=True)
def orca_rollout_advance(self_radius, seen_radius, max_speed, goal, neighbor_dist, max_neighbors,
                         time_horizon, dt, active, roll_pos, roll_vel, out_first_vel):
    """Advance a rollout made one world step earlier by that step, in place.

    For an env whose crowd has since moved exactly along the rollout's first step (the world
    reused its first velocities, and nothing reset, respawned or changed a goal), the rollout
    from the new state is the old one shifted by one step plus one new ORCA step from the old
    last state: the same inputs give the same float results (humans never see the robot).

    Args: as :func:`orca_step_batch` (no ``pos`` / ``vel``: the rollout holds them);
        ``roll_pos`` / ``roll_vel`` (B, H, K, 2) the rollout's positions 1..K steps ahead and
        the velocities that produced them (updated for the ``active`` envs);
        ``out_first_vel`` (B, H, 2) receives the new first-step velocities.
    Needs K >= 2 (with K = 1 nothing of the old rollout is kept: use
    :func:`orca_rollout_batch`).
    """
    b_n, h, k_n, _ = roll_pos.shape
    last_p = np.zeros((b_n, h, 2))
    last_v = np.zeros((b_n, h, 2))
    for b in range(b_n):
        if not active[b]:
            continue
        for i in range(h):
            for k in range(k_n - 1):
                roll_pos[b, i, k, 0] = roll_pos[b, i, k + 1, 0]
                roll_pos[b, i, k, 1] = roll_pos[b, i, k + 1, 1]
                roll_vel[b, i, k, 0] = roll_vel[b, i, k + 1, 0]
                roll_vel[b, i, k, 1] = roll_vel[b, i, k + 1, 1]
            last_p[b, i, 0] = roll_pos[b, i, k_n - 2, 0]
            last_p[b, i, 1] = roll_pos[b, i, k_n - 2, 1]
            last_v[b, i, 0] = roll_vel[b, i, k_n - 2, 0]
            last_v[b, i, 1] = roll_vel[b, i, k_n - 2, 1]
    nv = np.zeros((b_n, h, 2))
    orca_step_batch(last_p, last_v, self_radius, seen_radius, max_speed, goal, neighbor_dist,
                    max_neighbors, time_horizon, dt, active, nv)
    for b in range(b_n):
        if not active[b]:
            continue
        for i in range(h):
            p0 = last_p[b, i, 0]
            p1 = last_p[b, i, 1]
            p0 += nv[b, i, 0] * dt
            p1 += nv[b, i, 1] * dt
            roll_pos[b, i, k_n - 1, 0] = p0
            roll_pos[b, i, k_n - 1, 1] = p1
            roll_vel[b, i, k_n - 1, 0] = nv[b, i, 0]
            roll_vel[b, i, k_n - 1, 1] = nv[b, i, 1]
            out_first_vel[b, i, 0] = roll_vel[b, i, 0, 0]
            out_first_vel[b, i, 1] = roll_vel[b, i, 0, 1]


@njit(cache=True)
def orca_single(sx, sy, svx, svy, s_radius, max_speed, pref_x, pref_y,
                opos, ovel, orad, neighbor_dist, max_neighbors, time_horizon, dt):
    """One agent's ORCA velocity against an arbitrary set of others (used by the robot policy).

    Args: self scalars as in :func:`orca_velocity`; ``opos, ovel`` (M, 2), ``orad`` (M,) ORCA
    radii; neighbours are the ``max_neighbors`` closest within ``neighbor_dist``.
    Returns (vx, vy).
    """
    m = opos.shape[0]
    mn = max(1, min(max_neighbors, m))
    cand_d = np.empty(mn + 1)
    cand_j = np.empty(mn + 1, np.int64)
    range_sq = neighbor_dist * neighbor_dist
    n = 0
    if max_neighbors > 0:
        for j in range(m):
            ddx = opos[j, 0] - sx
            ddy = opos[j, 1] - sy
            d = ddx * ddx + ddy * ddy
            if d < range_sq:
                n, range_sq = _insert_neighbor(d, j, n, range_sq, mn, cand_d, cand_j)
    ox = np.empty(mn)
    oy = np.empty(mn)
    ovx = np.empty(mn)
    ovy = np.empty(mn)
    orr = np.empty(mn)
    for k in range(n):
        j = cand_j[k]
        ox[k] = opos[j, 0]
        oy[k] = opos[j, 1]
        ovx[k] = ovel[j, 0]
        ovy[k] = ovel[j, 1]
        orr[k] = orad[j]
    px = np.empty(mn)
    py = np.empty(mn)
    dx = np.empty(mn)
    dy = np.empty(mn)
    qpx = np.empty(mn)
    qpy = np.empty(mn)
    qdx = np.empty(mn)
    qdy = np.empty(mn)
    return orca_velocity(sx, sy, svx, svy, s_radius, max_speed, pref_x, pref_y,
                         ox, oy, ovx, ovy, orr, n, time_horizon, dt,
                         px, py, dx, dy, qpx, qpy, qdx, qdy)


def orca_new_velocities(pos: np.ndarray, vel: np.ndarray, radius: np.ndarray,
                        max_speed: np.ndarray, goal: np.ndarray, neighbor_dist: np.ndarray,
                        max_neighbors: int, time_horizon: float = 5.0, dt: float = 0.25,
                        seen_radius: np.ndarray | None = None) -> np.ndarray:
    """Convenience wrapper of :func:`orca_step_batch` with input checks.

    Args:
        pos, vel, goal: (B, H, 2) float64 (m, m/s).
        radius: (B, H) ORCA radii (m) (already padded); ``seen_radius`` (B, H, H) defaults to
            ``radius`` broadcast (everybody sees everybody's true radius).
        max_speed, neighbor_dist: (B, H).
    Returns:
        (B, H, 2) new velocities (m/s).
    """
    pos = np.ascontiguousarray(pos, dtype=np.float64)
    if pos.ndim != 3 or pos.shape[2] != 2:
        raise ValueError(f"pos must have shape (B, H, 2), got {pos.shape}")
    b, h, _ = pos.shape
    vel = np.ascontiguousarray(vel, dtype=np.float64)
    goal = np.ascontiguousarray(goal, dtype=np.float64)
    radius = np.ascontiguousarray(np.broadcast_to(radius, (b, h)), dtype=np.float64)
    max_speed = np.ascontiguousarray(np.broadcast_to(max_speed, (b, h)), dtype=np.float64)
    neighbor_dist = np.ascontiguousarray(np.broadcast_to(neighbor_dist, (b, h)), dtype=np.float64)
    for name, a in (("vel", vel), ("goal", goal)):
        if a.shape != pos.shape:
            raise ValueError(f"{name} must have shape {pos.shape}, got {a.shape}")
    if seen_radius is None:
        seen_radius = np.ascontiguousarray(np.broadcast_to(radius[:, None, :], (b, h, h)))
    else:
        seen_radius = np.ascontiguousarray(seen_radius, dtype=np.float64)
        if seen_radius.shape != (b, h, h):
            raise ValueError(f"seen_radius must have shape {(b, h, h)}, got {seen_radius.shape}")
    if time_horizon <= 0 or dt <= 0:
        raise ValueError("time_horizon and dt must be positive")
    out = np.zeros((b, h, 2))
    orca_step_batch(pos, vel, radius, seen_radius, max_speed, goal, neighbor_dist,
                    int(max_neighbors), float(time_horizon), float(dt),
                    np.ones(b, dtype=np.bool_), out)
    return out
