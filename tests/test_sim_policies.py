"""Classical robot policies and the rollout runner."""

from __future__ import annotations

import numpy as np
import pytest

from evonav.sim.config import SimConfig
from evonav.sim.policies import (NoisyPolicy, ObsPolicy, ORCAPolicy, ScaledPolicy,
                                 SocialForcePolicy, make_policy)
from evonav.sim.rollout import run_episodes
from test_sim_world import hand_world, place


def empty_scene_world():
    w = hand_world(1)
    place(w, [-4.0, -3.0], [4.0, 3.0], [[40.0, 40.0]])   # the only human is far away
    w._post(w.active)
    return w


@pytest.mark.parametrize("policy", [ORCAPolicy(), SocialForcePolicy()])
def test_policy_reaches_goal_in_empty_scene(policy):
    w = empty_scene_world()
    for _ in range(60):
        w.step(policy.act(w))
        if w.done[0]:
            break
    assert w.outcome[0] == 1  # success, in about 10 m / 1 m/s
    assert 40 <= w.t[0] <= 46


def test_orca_robot_avoids_a_static_human():
    w = hand_world(1)
    place(w, [-4.0, 0.0], [4.0, 0.0], [[0.0, 0.05]])     # human stands on the straight line
    w._post(w.active)
    pol = ORCAPolicy()
    closest = np.inf
    while not w.done[0]:
        w.step(pol.act(w))
        closest = min(closest, w.dmin[0])
    assert w.outcome[0] == 1 and closest > 0


def test_social_force_formula_one_step():
    w = hand_world(1)
    place(w, [0.0, 0.0], [10.0, 0.0], [[0.0, 1.0]])
    w._post(w.active)
    a = SocialForcePolicy().act(w)[0]
    # dv = KI (e_goal - v) + A exp((0.6 - 1) / B) * (0, -1); v' = dv * dt, clipped to 1
    push = 2 * np.exp(-0.4)
    np.testing.assert_allclose(a, [0.25, -0.25 * push], atol=1e-12)


def test_rollout_independent_of_batch_size_and_order():
    cfg = SimConfig(human_num=6, compute_truth=True)
    seeds = [301, 302, 303, 304, 305]
    pol = NoisyPolicy(ORCAPolicy(), 0.1)
    a = run_episodes(pol, seeds, cfg, batch_size=1)
    b = run_episodes(pol, seeds, cfg, batch_size=3)
    assert [r.seed for r in a] == seeds == [r.seed for r in b]
    for ra, rb in zip(a, b):
        np.testing.assert_array_equal(ra.robot_pos, rb.robot_pos)
        np.testing.assert_array_equal(ra.rewards, rb.rewards)
        assert ra.outcome == rb.outcome and ra.truth_future is not None
        assert ra.policy == "orca+noise0.1"
    rec = a[0]
    t = rec.num_steps
    assert rec.human_vel.shape == (t + 1, 6, 2) and rec.pred.shape == (t + 1, 6, 5, 2)
    assert rec.visible.dtype == bool and rec.outcome in ("success", "collision", "timeout")


def test_wrappers_and_names():
    w = empty_scene_world()
    base = SocialForcePolicy().act(w)
    np.testing.assert_allclose(ScaledPolicy(SocialForcePolicy(), 0.5).act(w), 0.5 * base)
    assert make_policy("sf").name == "social_force"
    with pytest.raises(ValueError, match="unknown policy"):
        make_policy("dwa")
    with pytest.raises(ValueError):
        NoisyPolicy(ORCAPolicy(), -1)
    obs_pol = ObsPolicy(lambda o: -o["robot_node"][:, :2])
    np.testing.assert_allclose(obs_pol.act(w)[0], [4.0, 3.0], atol=1e-6)
    with pytest.raises(ValueError, match="record=False"):
        run_episodes("orca", [1], SimConfig(human_num=2), record=False)


def test_orca_future_truth_same_with_or_without_world_truth():
    cfg = SimConfig(human_num=8)
    a = run_episodes(ORCAPolicy(), [401, 402], cfg, batch_size=2)
    b = run_episodes(ORCAPolicy(), [401, 402], cfg.replace(compute_truth=True), batch_size=2)
    for ra, rb in zip(a, b):
        np.testing.assert_array_equal(ra.robot_pos, rb.robot_pos)
        assert ra.truth_future is None and rb.truth_future is not None
