"""World: termination order, observation layout, predictions, truth rollout, respawns, views."""

from __future__ import annotations

import numpy as np
import pytest

from evonav.sim.config import SimConfig
from evonav.sim.world import COLLISION, RUNNING, SUCCESS, TIMEOUT, World

STILL = dict(random_goal_changing=False, end_goal_changing=False, randomize_attributes=False)


def hand_world(n_humans: int = 1, **kw) -> World:
    """A one-env world whose state the test then writes by hand."""
    cfg = SimConfig.preset("no_random", human_num=n_humans, max_human_num=max(n_humans, 3),
                           **{**STILL, **kw})
    w = World(cfg, 1, record=True)
    w.reset([0], [0])
    return w


def place(w: World, robot, goal, humans, human_goals=None, radius=0.3):
    w.robot_pos[0] = robot
    w.robot_start[0] = robot
    w.robot_goal[0] = goal
    w.robot_vel[0] = 0.0
    w.human_pos[0] = np.asarray(humans, float)
    w.human_goal[0] = np.asarray(human_goals if human_goals is not None else humans, float)
    w.human_vel[0] = 0.0
    w.human_radius[0] = radius
    w._orca_radius[0] = w.human_radius[0] + w.config.orca_pad
    w._seen_radius[0] = w._orca_radius[0][None, :]
    w.hist_robot_pos[0, 0] = robot


def test_collision_beats_success_and_timeout_beats_both():
    w = hand_world()
    # after the action the robot is 0.1 m from its goal and overlapping the (still) human
    place(w, [0.0, 0.0], [0.35, 0.0], [[0.25, 0.2]])
    w.step(np.array([[1.0, 0.0]]))
    assert w.outcome[0] == COLLISION and w.dmin[0] < 0
    w = hand_world()
    place(w, [0.0, 0.0], [0.35, 0.0], [[0.25, 0.2]])
    w.t[0] = w.max_steps - 1
    w.step(np.array([[1.0, 0.0]]))
    assert w.outcome[0] == TIMEOUT and w.t[0] == 196
    w = hand_world()
    place(w, [0.0, 0.0], [0.35, 0.0], [[5.0, 5.0]])
    w.step(np.array([[1.0, 0.0]]))
    assert w.outcome[0] == SUCCESS
    with pytest.raises(RuntimeError, match="done"):
        w.step(np.array([[1.0, 0.0]]))


def test_action_clipped_by_norm_and_bad_actions_rejected():
    w = hand_world()
    place(w, [0.0, 0.0], [5.0, 0.0], [[5.0, 5.0]])
    w.step(np.array([[3.0, 4.0]]))
    np.testing.assert_allclose(w.robot_vel[0], [0.6, 0.8])
    np.testing.assert_allclose(w.robot_pos[0], [0.15, 0.2])
    with pytest.raises(ValueError, match="shape"):
        w.step(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="non-finite"):
        w.step(np.array([[np.nan, 0.0]]))
    w.step(np.array([[0.5, 0.0]]))  # the world is unchanged by the rejected calls
    assert w.t[0] == 2


def test_observation_sorted_padded_and_predictions():
    w = hand_world(3)
    # humans: far (invisible), near, middle; all walking +x at 1 m/s after the step
    humans = [[0.0, 9.0], [0.0, 1.0], [0.0, -2.0]]
    place(w, [0.0, 0.0], [-5.0, 0.0], humans, human_goals=[[100.0, 9.0], [100.0, 1.0], [100.0, -2.0]])
    w.step(np.array([[0.0, 0.0]]))
    np.testing.assert_allclose(w.human_vel[0], [[1, 0]] * 3, atol=1e-12)
    assert w.visible[0].tolist() == [False, True, True]
    o = w.observe()
    assert o["spatial_edges"].shape == (1, 3, 12) and o["spatial_edges"].dtype == np.float32
    se = o["spatial_edges"][0]
    # row 0 = human 1 (1 m away), row 1 = human 2, row 2 = padding
    np.testing.assert_allclose(se[0, :4], [0.25, 1.0, 0.5, 1.0], atol=1e-6)
    np.testing.assert_allclose(se[0, 10:], [1.5, 1.0], atol=1e-6)
    np.testing.assert_allclose(se[1, :2], [0.25, -2.0], atol=1e-6)
    assert np.all(se[2] == 15.0)
    assert o["visible_masks"][0].tolist() == [1.0, 1.0, 0.0]
    assert o["detected_human_num"][0, 0] == 2
    np.testing.assert_allclose(o["robot_node"][0], [0, 0, 0.3, -5, 0, 1, np.pi / 2], atol=1e-6)
    np.testing.assert_allclose(o["temporal_edges"][0], [0, 0])
    # nobody visible -> detected 1, all padding
    place(w, [0.0, 0.0], [-5.0, 0.0], [[0, 9.0], [0, 10.0], [0, -11.0]])
    w.step(np.array([[0.0, 0.0]]))
    o = w.observe()
    assert o["detected_human_num"][0, 0] == 1 and np.all(o["spatial_edges"] == 15.0)


def test_visibility_is_surface_distance_le_range():
    w = hand_world(2)
    place(w, [0.0, 0.0], [-5.0, 0.0], [[5.6, 0.0], [0.0, 5.6001]], human_goals=None)
    w.step(np.array([[0.0, 0.0]]))
    assert w.visible[0].tolist() == [True, False]   # 5.6 - 0.3 - 0.3 = 5.0 <= 5


def test_const_vel_lag_uses_previous_belief():
    w = hand_world(1, const_vel_lag=True)
    place(w, [0.0, 0.0], [-5.0, 0.0], [[0.0, 2.0]], human_goals=[[100.0, 2.0]])
    w.step(np.array([[0.0, 0.0]]))
    # the human now walks at 1 m/s, but the lagged belief velocity (step 0) is zero
    np.testing.assert_allclose(w.pred[0, 0, :, 0], 0.25, atol=1e-12)
    w.step(np.array([[0.0, 0.0]]))
    np.testing.assert_allclose(w.pred[0, 0, :, 0], 0.5 + 0.25 * np.arange(1, 6), atol=1e-12)


def test_truth_rollout_is_the_future_and_cache_is_exact():
    cfg = SimConfig.preset("no_random", human_num=10, compute_truth=True,
                           random_goal_changing=False, end_goal_changing=False)
    w = World(cfg, 2, record=True)
    w.reset([0, 1], [5, 6])
    plain = World(cfg.replace(compute_truth=False), 2)
    plain.reset([0, 1], [5, 6])
    truths = []
    for _ in range(12):
        truths.append(w.truth.copy())
        a = np.tile([[0.0, 0.1]], (2, 1))
        w.step(a)
        plain.step(a)
        np.testing.assert_array_equal(w.human_pos, plain.human_pos)  # reused velocities exact
    hp = w.hist_human_pos
    for t in range(6):
        np.testing.assert_allclose(truths[t].transpose(0, 2, 1, 3), hp[:, t + 1:t + 6], atol=1e-12)


@pytest.mark.parametrize("setting,extra", [("random", {}), ("no_random", {}),
                                           ("random", {"predictor": "truth"})])
def test_advanced_truth_rollout_equals_recomputing_it(monkeypatch, setting, extra):
    """Advancing the previous step's truth rollout by one ORCA step gives exactly the numbers of
    a rollout from scratch, through goal changes, respawns and episode resets in a slot."""
    from evonav.sim.rollout import run_episodes

    cfg = SimConfig.preset(setting, human_num=12, compute_truth=True, **extra)
    seeds = list(range(40, 52))
    monkeypatch.setattr(World, "advance_truth", False)
    ref = run_episodes("orca", seeds, cfg, batch_size=4)
    import evonav.sim.world as world_mod

    calls = []
    inner = world_mod.orca_rollout_advance

    def spy(*args):
        calls.append(int(args[8].sum()))  # envs advanced this step
        return inner(*args)

    monkeypatch.setattr(world_mod, "orca_rollout_advance", spy)
    monkeypatch.setattr(World, "advance_truth", True)
    got = run_episodes("orca", seeds, cfg, batch_size=4)
    assert sum(calls) > 0.5 * sum(r.num_steps for r in got)  # most steps were advanced
    assert sum(r.info["num_respawns"] + r.info["num_goal_changes"] for r in got) > 0
    for a, b in zip(ref, got):
        for f in ("robot_pos", "human_pos", "human_vel", "truth_future", "pred", "rewards"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
        assert a.outcome == b.outcome


def test_goal_changes_and_respawns_happen_and_keep_history_consistent():
    cfg = SimConfig(human_num=20)
    w = World(cfg, 2, record=True)
    w.reset([0, 1], [1, 2])
    w.robot_pos[:] = [30.0, 30.0]   # park the robot far outside the crowd
    w.robot_goal[:] = [40.0, 40.0]
    for _ in range(90):
        w.step(np.zeros((2, 2)))
    assert not w.done.any()
    assert w.num_goal_changes.sum() > 0
    assert w.num_respawns.sum() > 0
    for b in range(2):
        rec = w.episode_record(b)
        assert rec.human_pos.shape == (rec.num_steps + 1, 20, 2)
        jumps = np.linalg.norm(np.diff(rec.human_pos, axis=0), axis=-1)
        # ordinary motion is at most v_pref * dt <= 1.5 * 0.25; larger jumps are respawns
        assert int((jumps > 0.376).sum()) == rec.info["num_respawns"]
        assert np.all(np.diff(rec.human_radius, axis=0)[jumps <= 0.376] == 0)


def test_crowdnav_neighbor_dist_modes():
    seeds = [3]
    shared = World(SimConfig(human_num=6), 1)
    shared.reset([0], seeds)
    own = World(SimConfig(human_num=6, orca_neighbor_dist_mode="per_human"), 1)
    own.reset([0], seeds)
    fixed = World(SimConfig(human_num=6, orca_neighbor_dist_mode="fixed"), 1)
    fixed.reset([0], seeds)
    for w in (shared, own, fixed):
        w.step(np.zeros((1, 2)))
    nd = shared.human_neighbor_dist[0]
    assert np.all(nd == nd[-1]) and 5 <= nd[0] <= 10
    assert len(set(own.human_neighbor_dist[0].tolist())) == 6
    assert own.human_neighbor_dist[0, -1] == nd[-1]
    assert np.all(fixed.human_neighbor_dist[0] == 10.0)


def test_inst_and_traj_are_read_only_views():
    w = hand_world(2)
    place(w, [0.0, 0.0], [5.0, 0.0], [[0.0, 3.0], [0.0, -3.0]])
    w.step(np.array([[1.0, 0.0]]))
    w.step(np.array([[1.0, 0.0]]))
    inst, traj = w.inst(0), w.traj(0)
    assert traj.shape == (3, 2) and not traj.flags.writeable
    np.testing.assert_allclose(traj[-1], [0.5, 0.0])
    assert inst["step"] == 2 and inst["time"] == 0.5
    assert inst["human_trajectories"].shape == (3, 2, 2)
    assert inst["human_predictions"].shape == (2, 5, 2)
    assert np.shares_memory(inst["human_trajectories"], w.hist_human_pos)
    with pytest.raises(ValueError):
        inst["human_positions"][0, 0] = 1.0


def test_reset_argument_errors():
    w = World(SimConfig(human_num=3), 2)
    with pytest.raises(ValueError, match="seeds"):
        w.reset([0, 1], [1])
    with pytest.raises(IndexError):
        w.reset([2], [1])
    with pytest.raises(ValueError, match="seed"):
        w.reset([0], [-1])
    with pytest.raises(TypeError):
        World({"human_num": 3}, 1)  # type: ignore[arg-type]
    assert w.outcome.tolist() == [RUNNING, RUNNING]
