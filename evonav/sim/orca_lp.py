"""One agent's ORCA velocity: RVO2's half-planes and 2-D linear programs, in numba.

:func:`orca_velocity` is an independent float64 implementation of the agent-agent part of RVO2's
``Agent::computeNewVelocity``: one ORCA half-plane per neighbour (cut-off circle, left/right leg,
or the collision case that uses the simulation time step), followed by the incremental 2-D
linear program (``linearProgram1/2``: :func:`_lp1`, :func:`_lp2`) and, when that is infeasible,
the "least violation" program ``linearProgram3`` (:func:`_lp3`). The LP is order dependent: the
caller passes the neighbours in RVO2's order (:mod:`evonav.sim.orca` selects them).

Units: metres, seconds, m/s.
"""

from __future__ import annotations

import math

from numba import njit

#: RVO2's ``RVO_EPSILON`` (parallel-line test).
RVO_EPSILON = 1e-5


@njit(cache=True, inline="always")
def _det(ax: float, ay: float, bx: float, by: float) -> float:
    return ax * by - ay * bx


@njit(cache=True)
def _lp1(px, py, dx, dy, line_no, radius, opt_x, opt_y, direction_opt):
    """RVO2 ``linearProgram1``: optimise on line ``line_no`` subject to lines ``< line_no``.

    Returns (ok, x, y)."""
    dot = px[line_no] * dx[line_no] + py[line_no] * dy[line_no]
    disc = dot * dot + radius * radius - (px[line_no] * px[line_no] + py[line_no] * py[line_no])
    if disc < 0.0:
        return False, 0.0, 0.0
    sq = math.sqrt(disc)
    t_left = -dot - sq
    t_right = -dot + sq
    for i in range(line_no):
        denom = _det(dx[line_no], dy[line_no], dx[i], dy[i])
        numer = _det(dx[i], dy[i], px[line_no] - px[i], py[line_no] - py[i])
        if abs(denom) <= RVO_EPSILON:
            if numer < 0.0:
                return False, 0.0, 0.0
            continue
        t = numer / denom
        if denom >= 0.0:
            t_right = min(t_right, t)
        else:
            t_left = max(t_left, t)
        if t_left > t_right:
            return False, 0.0, 0.0
    if direction_opt:
        if opt_x * dx[line_no] + opt_y * dy[line_no] > 0.0:
            return True, px[line_no] + t_right * dx[line_no], py[line_no] + t_right * dy[line_no]
        return True, px[line_no] + t_left * dx[line_no], py[line_no] + t_left * dy[line_no]
    t = dx[line_no] * (opt_x - px[line_no]) + dy[line_no] * (opt_y - py[line_no])
    if t < t_left:
        t = t_left
    elif t > t_right:
        t = t_right
    return True, px[line_no] + t * dx[line_no], py[line_no] + t * dy[line_no]


@njit(cache=True)
def _lp2(px, py, dx, dy, n, radius, opt_x, opt_y, direction_opt):
    """RVO2 ``linearProgram2``. Returns (index of the first failing line or n, x, y)."""
    if direction_opt:
        rx = opt_x * radius
        ry = opt_y * radius
    elif opt_x * opt_x + opt_y * opt_y > radius * radius:
        norm = math.sqrt(opt_x * opt_x + opt_y * opt_y)
        rx = opt_x / norm * radius
        ry = opt_y / norm * radius
    else:
        rx = opt_x
        ry = opt_y
    for i in range(n):
        if _det(dx[i], dy[i], px[i] - rx, py[i] - ry) > 0.0:
            ok, nx, ny = _lp1(px, py, dx, dy, i, radius, opt_x, opt_y, direction_opt)
            if not ok:
                return i, rx, ry
            rx = nx
            ry = ny
    return n, rx, ry


@njit(cache=True)
def _lp3(px, py, dx, dy, n, begin, radius, rx, ry, qpx, qpy, qdx, qdy):
    """RVO2 ``linearProgram3`` (no obstacle lines). ``q*`` are scratch arrays of length >= n."""
    distance = 0.0
    for i in range(begin, n):
        if _det(dx[i], dy[i], px[i] - rx, py[i] - ry) > distance:
            m = 0
            for j in range(i):
                determinant = _det(dx[i], dy[i], dx[j], dy[j])
                if abs(determinant) <= RVO_EPSILON:
                    if dx[i] * dx[j] + dy[i] * dy[j] > 0.0:
                        continue
                    lpx = 0.5 * (px[i] + px[j])
                    lpy = 0.5 * (py[i] + py[j])
                else:
                    s = _det(dx[j], dy[j], px[i] - px[j], py[i] - py[j]) / determinant
                    lpx = px[i] + s * dx[i]
                    lpy = py[i] + s * dy[i]
                ddx = dx[j] - dx[i]
                ddy = dy[j] - dy[i]
                nrm = math.sqrt(ddx * ddx + ddy * ddy)
                qpx[m] = lpx
                qpy[m] = lpy
                qdx[m] = ddx / nrm
                qdy[m] = ddy / nrm
                m += 1
            fail, nx, ny = _lp2(qpx, qpy, qdx, qdy, m, radius, -dy[i], dx[i], True)
            if fail >= m:
                rx = nx
                ry = ny
            distance = _det(dx[i], dy[i], px[i] - rx, py[i] - ry)
    return rx, ry


@njit(cache=True)
def orca_velocity(
    sx, sy, svx, svy, s_radius, max_speed, pref_x, pref_y,
    ox, oy, ovx, ovy, orad, n, time_horizon, dt,
    px, py, dx, dy, qpx, qpy, qdx, qdy,
):
    """New velocity of one agent given its ``n`` neighbours, already in RVO2 order.

    Args: self position/velocity/ORCA radius/max speed/preferred velocity (scalars); neighbour
    arrays ``ox, oy, ovx, ovy, orad`` of length >= n; ``time_horizon`` (s); ``dt`` simulation
    step (s, used in the collision case); ``px..qdy`` scratch arrays of length >= n.
    Returns (vx, vy) in m/s.
    """
    inv_tau = 1.0 / time_horizon
    for k in range(n):
        rpx = ox[k] - sx
        rpy = oy[k] - sy
        rvx = svx - ovx[k]
        rvy = svy - ovy[k]
        dist_sq = rpx * rpx + rpy * rpy
        comb = s_radius + orad[k]
        comb_sq = comb * comb
        if dist_sq > comb_sq:
            wx = rvx - inv_tau * rpx
            wy = rvy - inv_tau * rpy
            w_len_sq = wx * wx + wy * wy
            dot1 = wx * rpx + wy * rpy
            if dot1 < 0.0 and dot1 * dot1 > comb_sq * w_len_sq:
                w_len = math.sqrt(w_len_sq)
                uwx = wx / w_len
                uwy = wy / w_len
                ldx = uwy
                ldy = -uwx
                ux = (comb * inv_tau - w_len) * uwx
                uy = (comb * inv_tau - w_len) * uwy
            else:
                leg = math.sqrt(dist_sq - comb_sq)
                if _det(rpx, rpy, wx, wy) > 0.0:
                    ldx = (rpx * leg - rpy * comb) / dist_sq
                    ldy = (rpx * comb + rpy * leg) / dist_sq
                else:
                    ldx = -(rpx * leg + rpy * comb) / dist_sq
                    ldy = -(-rpx * comb + rpy * leg) / dist_sq
                dot2 = rvx * ldx + rvy * ldy
                ux = dot2 * ldx - rvx
                uy = dot2 * ldy - rvy
        else:
            inv_dt = 1.0 / dt
            wx = rvx - inv_dt * rpx
            wy = rvy - inv_dt * rpy
            w_len = math.sqrt(wx * wx + wy * wy)
            uwx = wx / w_len
            uwy = wy / w_len
            ldx = uwy
            ldy = -uwx
            ux = (comb * inv_dt - w_len) * uwx
            uy = (comb * inv_dt - w_len) * uwy
        px[k] = svx + 0.5 * ux
        py[k] = svy + 0.5 * uy
        dx[k] = ldx
        dy[k] = ldy
    fail, rx, ry = _lp2(px, py, dx, dy, n, max_speed, pref_x, pref_y, False)
    if fail < n:
        rx, ry = _lp3(px, py, dx, dy, n, fail, max_speed, rx, ry, qpx, qpy, qdx, qdy)
    return rx, ry


__all__ = ["RVO_EPSILON", "orca_velocity"]
