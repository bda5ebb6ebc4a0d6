"""Built-in CrowdNav++ reward: every branch of the chain on hand-built states, values by hand."""

from __future__ import annotations

import numpy as np
import pytest

from evonav.sim.rewards import CrowdNavReward, PythonReward, make_reward
from test_sim_world import hand_world, place

IDS = np.array([0])


def setup(robot, goal, humans, human_goals=None, **kw):
    w = hand_world(len(humans), **kw)
    place(w, robot, goal, humans, human_goals)
    r = CrowdNavReward()
    r.reset(w, IDS)
    return w, r


def step(w, r, action):
    w.step(np.array([action], float))
    return float(r(w, IDS)[0])


def test_potential_shaping():
    w, r = setup([0, 0], [5, 0], [[0, 20.0]])
    assert step(w, r, [1, 0]) == pytest.approx(2 * (-4.75 + 5.0))      # 0.5
    assert step(w, r, [0, 1]) == pytest.approx(2 * (-np.hypot(4.75, 0.25) + 4.75))


def test_danger_pays_penalty_and_freezes_potential():
    # after the step the robot is at (0.25, 0): human 0.7 m away centre to centre -> dmin = 0.1
    w, r = setup([0, 0], [5, 0], [[0.25, 0.7]])
    assert step(w, r, [1, 0]) == pytest.approx((0.1 - 0.25) * 10 * 0.25)   # -0.375
    assert r.last_danger[0] and r.last_danger_dist[0] == pytest.approx(0.1)
    w.human_pos[0, 0] = [0.0, 20.0]
    w.human_goal[0, 0] = [0.0, 20.0]
    # potential still -5 (not updated on the danger step): 2 * (-4.5 + 5) = 1.0
    assert step(w, r, [1, 0]) == pytest.approx(1.0)


def test_future_intrusion_term():
    # human walks straight at the robot's new position at 1 m/s: after the step it is at
    # (0.25, 1.2), constant-velocity predictions 0.95, 0.70, 0.45, ... -> first within 0.6 at k=3
    w, r = setup([0, 0], [5, 0], [[0.25, 1.45]], human_goals=[[0.25, -100.0]])
    got = step(w, r, [1, 0])
    np.testing.assert_allclose(w.human_vel[0, 0], [0, -1], atol=1e-12)
    assert got == pytest.approx(0.5 - 20 / 2 ** 4)                       # -0.75


def test_collision_success_timeout_with_future_term():
    # collision: human sits where the robot arrives; its prediction (k=1) is within 0.6 -> -5
    w, r = setup([0, 0], [5, 0], [[0.25, 0.2]])
    assert step(w, r, [1, 0]) == pytest.approx(-20 - 5)
    w, r = setup([0, 0], [0.3, 0], [[5, 5.0]])
    assert step(w, r, [1, 0]) == pytest.approx(10.0)
    w, r = setup([0, 0], [5, 0], [[5, 5.0]])
    w.t[0] = w.max_steps - 1
    assert step(w, r, [1, 0]) == pytest.approx(0.0)


def test_invisible_humans_do_not_intrude():
    w, r = setup([0, 0], [5, 0], [[0.25, 1.45]], human_goals=[[0.25, -100.0]], sensing_range=0.1)
    got = step(w, r, [1, 0])
    assert not w.visible[0, 0]
    assert got == pytest.approx(0.5)


def test_future_danger_zone_uses_truth():
    w, r = setup([0, 0], [5, 0], [[0.25, 1.45]], human_goals=[[0.25, -100.0]],
                 compute_truth=True, danger_zone="future")
    w._next_valid[:] = False    # the hand-placed state invalidates the reset-time truth cache
    got = step(w, r, [1, 0])
    # true future centre distances 0.95, 0.70, 0.45, 0.20, 0.05 -> closest intrusion 0.05 m; danger
    # reward (dmin - 0.25) * 2.5 with dmin = 0.6 (positive, as in CrowdNav++'s test phase) + the
    # future term of the const-vel prediction (k=3: -1.25)
    assert r.last_danger[0] and r.last_danger_dist[0] == pytest.approx(0.05)
    assert got == pytest.approx((0.6 - 0.25) * 2.5 - 1.25)


def test_python_reward_adapter_and_errors():
    seen = {}

    def fn(inst, traj):
        seen["step"] = inst["step"]
        return float(traj[-1][0] - traj[0][0])

    w, _ = setup([0, 0], [5, 0], [[0, 20.0]])
    pr = make_reward(fn)
    assert isinstance(pr, PythonReward)
    w.step(np.array([[1.0, 0.0]]))
    assert pr(w, IDS)[0] == pytest.approx(0.25) and seen["step"] == 1
    with pytest.raises(ValueError, match="non-finite"):
        PythonReward(lambda i, t: float("nan"))(w, IDS)
    with pytest.raises(ValueError, match="expected a float"):
        PythonReward(lambda i, t: "x")(w, IDS)
    with pytest.raises(ValueError, match="unknown reward"):
        make_reward("eureka")
    assert isinstance(make_reward(None), CrowdNavReward)
