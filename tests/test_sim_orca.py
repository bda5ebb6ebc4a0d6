"""Our numba ORCA against pyrvo (pybind11 binding of the C++ RVO2 library) as the oracle.

RVO2 computes in float32, we in float64. Each step we feed both the same state (pyrvo's own
float32 positions/velocities) and compare the new velocities. Two float32 effects can flip a
discrete branch and give a different (both valid) answer: agents exactly in contact (ORCA
converges to ``|p_i - p_j| = r_i + r_j``, so the "collision" test ``dist^2 > (r_i + r_j)^2`` is a
coin flip at float32 precision) and an infeasible LP solved by ``linearProgram3`` with
near-parallel lines. Mismatches are only allowed where one of these holds, and must stay rare.
"""

from __future__ import annotations

import numpy as np
import pytest

from evonav.sim.orca import orca_new_velocities, orca_single

pyrvo = pytest.importorskip("pyrvo")

DT = 0.25
TAU = 5.0
TOL = 1e-4  # m/s; position error per step = TOL * dt


def _scenario(seed: int, h: int = 20):
    rs = np.random.RandomState(seed)
    r_circle = 6 * np.sqrt(2)
    ang = rs.uniform(0, 2 * np.pi, h)
    p = np.stack([r_circle * np.cos(ang) + 2 * rs.rand(h), r_circle * np.sin(ang) + 2 * rs.rand(h)], 1)
    radius = rs.uniform(0.3, 0.5, h) + 0.16
    v_pref = rs.uniform(0.5, 1.5, h)
    nd = rs.uniform(5, 10, h)
    f32 = lambda a: a.astype(np.float32).astype(np.float64)  # noqa: E731
    return f32(p), f32(-p), f32(radius), f32(v_pref), f32(nd)


def _pref(p, g):
    v = g - p
    d = np.linalg.norm(v, axis=1, keepdims=True)
    return np.where(d > 1, v / np.maximum(d, 1e-300), v)


def _state(sim, h):
    p = np.array([sim.get_agent_position(i).to_tuple() for i in range(h)])
    v = np.array([sim.get_agent_velocity(i).to_tuple() for i in range(h)])
    return p, v


def _lines(sim, i):
    out = []
    for k in range(sim.get_agent_num_orca_lines(i)):
        d, p = sim.get_agent_orca_line(i, k)
        out.append((np.array(d), np.array(p)))
    return out


def _explained(p, radius, i, rvo_lines, rvo_vel, max_speed) -> bool:
    """Contact near-tie; RVO2's answer violates one of its own lines (LP3 was used); the answer
    sits on two nearly parallel active lines (|det| < 0.05), or on an active line nearly tangent
    to the max-speed circle (``linearProgram1``'s discriminant ~ 0): float32 errors amplified."""
    d2 = ((p - p[i]) ** 2).sum(1)
    c2 = (radius + radius[i]) ** 2
    rel = np.abs(d2 - c2) / c2
    rel[i] = np.inf
    if rel.min() < 1e-5:
        return True
    active = []
    for d, q in rvo_lines:
        viol = d[0] * (q[1] - rvo_vel[1]) - d[1] * (q[0] - rvo_vel[0])
        if viol > 1e-6:
            return True
        if abs(viol) < 1e-5:
            active.append(d)
            if abs(abs(d[0] * q[1] - d[1] * q[0]) - max_speed) < 1e-3:
                return True
    for a in range(len(active)):
        for b in range(a):
            if abs(active[a][0] * active[b][1] - active[a][1] * active[b][0]) < 0.05:
                return True
    return False


@pytest.mark.parametrize("seed,max_nb", [(0, 19), (1, 6), (2, 19), (3, 6), (4, 19), (5, 19), (8, 19)])
def test_orca_matches_rvo2_shared_simulator(seed, max_nb):
    h = 20
    p0, goal, radius, v_pref, nd = _scenario(seed, h)
    sim = pyrvo.RVOSimulator(DT, 10.0, max_nb, TAU, TAU, 0.46, 1.0)
    for i in range(h):
        sim.add_agent(tuple(p0[i]), float(nd[i]), max_nb, TAU, TAU, float(radius[i]),
                      float(v_pref[i]), (0.0, 0.0))
    mismatches = unexplained = 0
    max_dev_ok = 0.0
    for _ in range(200):
        p, v = _state(sim, h)
        pref = _pref(p, goal)
        for i in range(h):
            sim.set_agent_pref_velocity(i, tuple(pref[i]))
        sim.do_step()
        rvo = np.array([sim.get_agent_velocity(i).to_tuple() for i in range(h)])
        # our kernel derives the preferred velocity itself, in float64, from the same goal
        ours = orca_new_velocities(p[None], v[None], radius[None], v_pref[None], goal[None],
                                   nd[None], max_nb, TAU, DT)[0]
        dev = np.abs(ours - rvo).max(axis=1)
        for i in np.nonzero(dev > TOL)[0]:
            mismatches += 1
            if not _explained(p, radius, i, _lines(sim, i), rvo[i], v_pref[i]):
                unexplained += 1
        max_dev_ok = max(max_dev_ok, float(dev[dev <= TOL].max()))
    assert unexplained == 0
    assert mismatches <= 0.005 * 200 * h
    assert max_dev_ok <= TOL


def test_orca_matches_rvo2_per_human_simulators():
    """CrowdNav++ runs one RVO2 simulator per human (self = agent 0 with its v_pref, the others with
    max speed 1 and preferred velocity 0, all with the shared neighbour range). Emulate exactly
    that and check against our batched kernel on the same (float64, CrowdNav++-integrated) states."""
    h = 20
    p, goal, radius, v_pref, nd = _scenario(7, h)
    nd_shared = float(nd[-1])
    sims = []
    for i in range(h):
        others = [j for j in range(h) if j != i]
        s = pyrvo.RVOSimulator(DT, nd_shared, h - 1, TAU, TAU, float(radius[i]), 1.0)
        s.add_agent(tuple(p[i]), nd_shared, h - 1, TAU, TAU, float(radius[i]), float(v_pref[i]),
                    (0.0, 0.0))
        for j in others:
            s.add_agent(tuple(p[j]), nd_shared, h - 1, TAU, TAU, float(radius[j]), 1.0, (0.0, 0.0))
        sims.append((s, others))
    v = np.zeros_like(p)
    mismatches = unexplained = 0
    for _ in range(200):
        new = np.zeros_like(v)
        for i, (s, others) in enumerate(sims):
            s.set_agent_position(0, tuple(p[i]))
            s.set_agent_velocity(0, tuple(v[i]))
            for k, j in enumerate(others):
                s.set_agent_position(k + 1, tuple(p[j]))
                s.set_agent_velocity(k + 1, tuple(v[j]))
                s.set_agent_pref_velocity(k + 1, (0.0, 0.0))
            d = goal[i] - p[i]
            n = np.linalg.norm(d)
            s.set_agent_pref_velocity(0, tuple(d / n if n > 1 else d))
            s.do_step()
            new[i] = s.get_agent_velocity(0).to_tuple()
        ours = orca_new_velocities(p[None], v[None], radius[None], v_pref[None], goal[None],
                                   np.full((1, h), nd_shared), h - 1, TAU, DT)[0]
        dev = np.abs(ours - new).max(axis=1)
        for i in np.nonzero(dev > TOL)[0]:
            mismatches += 1
            s, _ = sims[i]
            if not _explained(p, radius, i, _lines(s, 0), new[i], v_pref[i]):
                unexplained += 1
        v = new
        p = p + v * DT
    assert unexplained == 0
    assert mismatches <= 0.005 * 200 * h


def test_free_agent_takes_preferred_velocity_capped():
    p = np.array([[[0.0, 0.0], [50.0, 50.0]]])
    goal = np.array([[[10.0, 0.0], [50.0, 50.3]]])
    v = orca_new_velocities(p, np.zeros_like(p), np.full((1, 2), 0.46), np.array([[0.7, 1.5]]),
                            goal, np.full((1, 2), 10.0), 1)
    np.testing.assert_allclose(v[0, 0], [0.7, 0.0], atol=1e-12)   # unit pref, capped at v_pref
    np.testing.assert_allclose(v[0, 1], [0.0, 0.3], atol=1e-12)   # within 1 m: raw goal vector


def test_head_on_agents_do_not_collide():
    p = np.array([[[-4.0, 0.0], [4.0, 0.01]]])
    goal = np.array([[[4.0, 0.0], [-4.0, 0.0]]])
    v = np.zeros_like(p)
    r = np.full((1, 2), 0.46)
    for _ in range(60):
        v = orca_new_velocities(p, v, r, np.ones((1, 2)), goal, np.full((1, 2), 10.0), 1)
        p = p + v * DT
        assert np.linalg.norm(p[0, 0] - p[0, 1]) > 0.92 - 1e-6
    assert np.linalg.norm(p[0, 0] - goal[0, 0]) < 0.5


def test_orca_single_matches_batch_view():
    p0, goal, radius, v_pref, nd = _scenario(3, 8)
    v = np.random.default_rng(0).normal(size=(8, 2)) * 0.3
    batch = orca_new_velocities(p0[None], v[None], radius[None], v_pref[None], goal[None],
                                nd[None], 7)[0]
    i = 2
    others = [j for j in range(8) if j != i]
    d = goal[i] - p0[i]
    n = np.linalg.norm(d)
    pr = d / n if n > 1 else d
    single = orca_single(p0[i, 0], p0[i, 1], v[i, 0], v[i, 1], radius[i], v_pref[i], pr[0], pr[1],
                         p0[others], v[others], radius[others], nd[i], 7, TAU, DT)
    np.testing.assert_allclose(single, batch[i], atol=1e-12)


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match="pos must have shape"):
        orca_new_velocities(np.zeros((3, 2)), np.zeros((3, 2)), 0.4, 1.0, np.zeros((3, 2)), 10.0, 2)
    with pytest.raises(ValueError, match="vel must have shape"):
        orca_new_velocities(np.zeros((1, 3, 2)), np.zeros((1, 2, 2)), 0.4, 1.0,
                            np.zeros((1, 3, 2)), 10.0, 2)
