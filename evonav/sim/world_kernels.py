"""The numba kernels of :class:`evonav.sim.world.World`: one step's motion, the humans' end-goal
test, the observation-side state (visibility, closest surface distance, constant-velocity
predictions) and the CrowdNav++ observation rows.

Every kernel works in place on the world's arrays with a leading env axis (B envs, H humans,
K prediction steps; float64, metres, seconds, m/s) and touches only the envs its mask or id list
names.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _move(robot_pos, robot_vel, actions, v_max, human_pos, human_vel, new_vel, dt, active, t):
    """Clip actions by norm, set velocities and integrate positions of active envs."""
    b_n, h, _ = human_pos.shape
    for b in range(b_n):
        if not active[b]:
            continue
        ax = actions[b, 0]
        ay = actions[b, 1]
        n = np.sqrt(ax * ax + ay * ay)
        if n > v_max:
            ax = ax / n * v_max
            ay = ay / n * v_max
        robot_vel[b, 0] = ax
        robot_vel[b, 1] = ay
        robot_pos[b, 0] += ax * dt
        robot_pos[b, 1] += ay * dt
        for i in range(h):
            human_vel[b, i, 0] = new_vel[b, i, 0]
            human_vel[b, i, 1] = new_vel[b, i, 1]
            human_pos[b, i, 0] += new_vel[b, i, 0] * dt
            human_pos[b, i, 1] += new_vel[b, i, 1] * dt
        t[b] += 1


@njit(cache=True)
def _goal_reached(human_pos, human_goal, human_radius, active, out):
    """out[b, i] = ||g - p|| < r (CrowdNav++'s end-goal test). Returns any()."""
    b_n, h, _ = human_pos.shape
    anyr = False
    for b in range(b_n):
        for i in range(h):
            r = False
            if active[b]:
                dx = human_goal[b, i, 0] - human_pos[b, i, 0]
                dy = human_goal[b, i, 1] - human_pos[b, i, 1]
                r = np.sqrt(dx * dx + dy * dy) < human_radius[b, i]
            out[b, i] = r
            anyr = anyr or r
    return anyr


@njit(cache=True)
def _observe_state(robot_pos, robot_radius, human_pos, human_vel, human_radius, belief_vel,
                   sensing_range, dt, lag, mask, visible, dmin, pred, nvis):
    """Visibility (surface distance <= range), closest surface distance, const-vel predictions.

    pred[b, i, k] = p_i + (k+1) dt v_i, with v the current velocity, or (lag) the velocity the
    robot believed one step earlier (CrowdNav++'s ``prev_human_pos``); belief_vel is then updated
    with the velocities of the visible humans."""
    b_n, h, _ = human_pos.shape
    k_n = pred.shape[2]
    for b in range(b_n):
        if not mask[b]:
            continue
        best = np.inf
        cnt = 0
        for i in range(h):
            dx = human_pos[b, i, 0] - robot_pos[b, 0]
            dy = human_pos[b, i, 1] - robot_pos[b, 1]
            d = np.sqrt(dx * dx + dy * dy) - robot_radius - human_radius[b, i]
            if d < best:
                best = d
            vis = d <= sensing_range
            visible[b, i] = vis
            if vis:
                cnt += 1
            if lag:
                vx = belief_vel[b, i, 0]
                vy = belief_vel[b, i, 1]
            else:
                vx = human_vel[b, i, 0]
                vy = human_vel[b, i, 1]
            for k in range(k_n):
                pred[b, i, k, 0] = human_pos[b, i, 0] + (k + 1) * dt * vx
                pred[b, i, k, 1] = human_pos[b, i, 1] + (k + 1) * dt * vy
            if vis:
                belief_vel[b, i, 0] = human_vel[b, i, 0]
                belief_vel[b, i, 1] = human_vel[b, i, 1]
        dmin[b] = best
        nvis[b] = cnt


@njit(cache=True)
def _build_obs(env_ids, robot_pos, robot_vel, robot_goal, robot_radius, v_pref, theta,
               human_pos, visible, pred, pad, robot_node, temporal, spatial, masks, detected):
    """CrowdNav++ ``CrowdSimPred`` observation rows for ``env_ids`` (output row n = env_ids[n]).

    spatial[n, r] = [p - x, p1 - x, ..., pK - x] of the r-th closest visible human (x = robot
    position now), remaining rows = pad; masks[n, :nvis] = 1; detected = max(nvis, 1)."""
    h = human_pos.shape[1]
    k_n = pred.shape[2]
    h_max = spatial.shape[1]
    order = np.empty(h, np.int64)
    dist = np.empty(h)
    for n in range(env_ids.shape[0]):
        b = env_ids[n]
        rx = robot_pos[b, 0]
        ry = robot_pos[b, 1]
        robot_node[n, 0] = rx
        robot_node[n, 1] = ry
        robot_node[n, 2] = robot_radius
        robot_node[n, 3] = robot_goal[b, 0]
        robot_node[n, 4] = robot_goal[b, 1]
        robot_node[n, 5] = v_pref
        robot_node[n, 6] = theta
        temporal[n, 0] = robot_vel[b, 0]
        temporal[n, 1] = robot_vel[b, 1]
        m = 0
        for i in range(h):
            if visible[b, i]:
                dx = human_pos[b, i, 0] - rx
                dy = human_pos[b, i, 1] - ry
                d = np.sqrt(dx * dx + dy * dy)
                k = m
                while k > 0 and d < dist[k - 1]:
                    dist[k] = dist[k - 1]
                    order[k] = order[k - 1]
                    k -= 1
                dist[k] = d
                order[k] = i
                m += 1
        for r in range(h_max):
            if r < m:
                i = order[r]
                spatial[n, r, 0] = human_pos[b, i, 0] - rx
                spatial[n, r, 1] = human_pos[b, i, 1] - ry
                for k in range(k_n):
                    spatial[n, r, 2 + 2 * k] = pred[b, i, k, 0] - rx
                    spatial[n, r, 3 + 2 * k] = pred[b, i, k, 1] - ry
                masks[n, r] = 1.0
            else:
                for c in range(spatial.shape[2]):
                    spatial[n, r, c] = pad
                masks[n, r] = 0.0
        detected[n, 0] = max(m, 1)
