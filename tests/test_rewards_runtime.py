"""Output checks, exception translation, timers and the in-process GuardedReward."""

from __future__ import annotations

import signal
import time

import numpy as np
import pytest

from evonav.rewards import (SEED_REWARD_SOURCE, CandidateError, GuardedReward, SandboxLimits,
                            episode_rewards_inprocess, inst_traj_from_record, load_candidate,
                            sample_states, synthetic_episode)
from evonav.rewards.builtin import compile_trusted
from evonav.rewards.runtime import (CallTimeout, OneShotTimer, TickTimer, check_output,
                                    compile_candidate, error_from_exception)


@pytest.mark.parametrize("value,expect", [
    (1.5, 1.5), (np.float64(-2.0), -2.0), (np.float32(0.25), 0.25), (3, 3.0),
    (np.int64(-4), -4.0), (np.array(0.5), 0.5), (np.array(2), 2.0), (1e6, 1e6), (-1e6, -1e6),
])
def test_check_output_accepts(value, expect):
    out = check_output(value, 1e6)
    assert out == expect and type(out) is float


@pytest.mark.parametrize("value,kind", [
    (float("nan"), "non_finite"), (float("inf"), "non_finite"), (np.float32("-inf"), "non_finite"),
    (np.array(np.nan), "non_finite"), (True, "wrong_type"), (np.bool_(False), "wrong_type"),
    (np.array([1.0]), "wrong_type"), (np.zeros((2, 2)), "wrong_type"), (None, "wrong_type"),
    ("1.0", "wrong_type"), ([1.0], "wrong_type"), (1 + 2j, "wrong_type"),
    (np.array(True), "wrong_type"), (1e6 + 1, "magnitude"), (-1e7, "magnitude"),
    (10 ** 400, "magnitude"), (np.int64(2_000_000), "magnitude"),
])
def test_check_output_rejects(value, kind):
    with pytest.raises(CandidateError) as ei:
        check_output(value, 1e6)
    assert ei.value.kind == kind


def test_error_translation_points_into_candidate():
    src = "def helper(x):\n    return 1 / x\n\ndef compute_reward(inst, traj):\n    return helper(0)\n"
    fn = compile_candidate(src, "compute_reward")
    try:
        fn(None, None)
    except ZeroDivisionError as e:
        err = error_from_exception(e, src, "episode 2, step 9")
    assert err.kind == "exception"
    assert err.message == "line 2: ZeroDivisionError: division by zero (episode 2, step 9)"
    assert "line 5, in compute_reward" in err.detail and "return 1 / x" in err.detail
    assert "evonav" not in err.detail  # only the candidate's own frames


def test_error_translation_shortens_recursion():
    src = "def compute_reward(inst, traj):\n    return compute_reward(inst, traj)\n"
    fn = compile_candidate(src, "compute_reward")
    try:
        fn(None, None)
    except RecursionError as e:
        err = error_from_exception(e, src)
    assert err.kind == "exception" and "more frames" in err.detail
    assert len(err.detail) < 2000


def test_one_shot_timer_interrupts_and_restores_handler():
    before = signal.getsignal(signal.SIGALRM)
    t = OneShotTimer(0.05)
    t0 = time.perf_counter()
    with pytest.raises(CallTimeout):
        t.arm()
        while True:
            pass
    t.disarm()
    assert time.perf_counter() - t0 < 2.0
    t.uninstall()
    assert signal.getsignal(signal.SIGALRM) == before


def test_tick_timer_budget():
    with pytest.raises(CallTimeout, match="budget"):
        with TickTimer(call_timeout_s=10.0, eval_timeout_s=0.1) as tt:
            while True:
                tt.call_start = time.perf_counter()
    assert signal.getitimer(signal.ITIMER_REAL) == (0.0, 0.0)


def test_guarded_reward_matches_trusted_path():
    rec = synthetic_episode(3, steps=15, humans=4, stop_at_outcome=False)
    g = GuardedReward(load_candidate(SEED_REWARD_SOURCE))
    got = [g(*inst_traj_from_record(rec, t)) for t in range(1, rec.num_steps + 1)]
    ref = episode_rewards_inprocess(compile_trusted(SEED_REWARD_SOURCE), rec)
    np.testing.assert_array_equal(got, ref)
    assert g.calls == rec.num_steps and g.timed
    g.close()


def test_guarded_reward_failures():
    inst, traj = sample_states(1, 0)[0]
    lim = SandboxLimits(call_timeout_s=0.1)
    loop = GuardedReward("def compute_reward(inst, traj):\n    while True:\n        pass\n", lim)
    with pytest.raises(CandidateError) as ei:
        loop(inst, traj)
    assert ei.value.kind == "timeout" and ei.value.message[:7] in ("line 2:", "line 3:")
    loop.close()
    nan = GuardedReward("def compute_reward(inst, traj):\n    return float('nan')\n")
    with pytest.raises(CandidateError) as ei:
        nan(inst, traj)
    assert ei.value.kind == "non_finite" and "(call 1)" in ei.value.message
    with pytest.raises(CandidateError) as ei:
        GuardedReward("import os\ndef compute_reward(inst, traj):\n    return 0.0\n")
    assert ei.value.kind == "import"
    body = GuardedReward("def compute_reward(inst, traj):\n    return inst['robot_goal'][5]\n")
    with pytest.raises(CandidateError) as ei:
        body(inst, traj)
    assert ei.value.kind == "exception" and "IndexError" in ei.value.message


def test_guarded_reward_module_body_timeout():
    with pytest.raises(CandidateError) as ei:
        GuardedReward("X = 10 ** 10 ** 7\ndef compute_reward(inst, traj):\n    return 0.0\n",
                      SandboxLimits(call_timeout_s=0.2))
    # big-int power runs in C; the timer fires when it returns (timeout) unless it finishes
    assert ei.value.kind in ("timeout", "memory")


def test_training_states_are_private_copies():
    """GuardedReward hands the candidate copies: no array shares memory with (or has a base
    reaching) the simulator's writeable buffers."""
    from evonav.rewards.episodes import private_copy
    from evonav.rewards.interface import make_inst, make_traj

    rng = np.random.default_rng(0)
    hist = rng.normal(size=(10, 3, 2))   # stands in for World.hist_human_pos (writeable)
    robot = rng.normal(size=(10, 2))
    goal = np.array([1.0, 2.0])
    inst = make_inst(robot_start=robot[0], robot_goal=goal, robot_radius=0.3, v_max=1.0,
                     goal_threshold=0.3, dt=0.25, step=4, time_limit=50.0, sensing_range=5.0,
                     robot_velocity=robot[4], human_trajectories=hist[:5],
                     human_velocities=hist[4], human_radii_history=np.ones((5, 3)),
                     human_visible=np.ones(3, bool), human_predictions=rng.normal(size=(3, 5, 2)))
    traj = make_traj(robot[:5])
    assert np.shares_memory(inst["human_trajectories"], hist)  # the simulator's view
    ci, ct = private_copy(inst, traj)
    for k, v in ci.items():
        if isinstance(v, np.ndarray):
            assert not np.shares_memory(v, hist) and not np.shares_memory(v, robot), k
            assert not np.shares_memory(v, goal) and not v.flags.writeable, k
            np.testing.assert_array_equal(v, inst[k])
        else:
            assert v == inst[k]
    assert ct.base is None and not np.shares_memory(ct, robot)


def test_simulator_hands_the_guard_owned_copies_with_the_same_rewards():
    """In an env, a GuardedReward is called through ``call_owned`` with ``world.inst(b,
    copy=True)``: what the candidate sees shares no memory with the world's buffers and is
    read-only, and the rewards equal those of the copy-inside-the-guard path, step for step."""
    from evonav.sim.config import SimConfig
    from evonav.sim.env import CrowdNavVecEnv

    seen = []
    guard = GuardedReward(SEED_REWARD_SOURCE)
    inner = guard.fn  # the seed reward, behind a probe that records what it is given

    def probe(inst, traj):
        seen.append((inst, traj))
        return inner(inst, traj)

    guard.fn = probe
    rows = {}
    for name, reward in (("owned", guard), ("copied", lambda i, t: guard(i, t))):
        env = CrowdNavVecEnv(4, SimConfig(human_num=5), reward=reward, seed=3)
        env.reset()
        acts = np.random.default_rng(0).uniform(-1, 1, size=(12, 4, 2)).astype(np.float32)
        out = []
        for a in acts:
            env.step_async(a)
            out.append(env.step_wait()[1])
            if name == "owned":
                w = env.world
                buffers = [w.hist_human_pos, w.hist_human_radius, w.hist_robot_pos, w.robot_vel,
                           w.human_vel, w.visible, w.pred, w.robot_start, w.robot_goal]
                for inst, traj in seen:
                    arrays = [v for v in inst.values() if isinstance(v, np.ndarray)] + [traj]
                    for v in arrays:
                        assert not v.flags.writeable
                        assert not any(np.shares_memory(v, buf) for buf in buffers)
                seen.clear()
        rows[name] = np.concatenate(out)
    np.testing.assert_array_equal(rows["owned"], rows["copied"])


def test_world_inst_copy_equals_the_views():
    from evonav.sim.config import SimConfig
    from evonav.sim.env import CrowdNavVecEnv

    env = CrowdNavVecEnv(2, SimConfig(human_num=4), reward="crowdnav", seed=1)
    env.reset()
    for _ in range(5):
        env.step_async(np.full((2, 2), 0.5, np.float32))
        env.step_wait()
    w = env.world
    view, own = w.inst(1), w.inst(1, copy=True)
    assert list(view) == list(own)
    for k, v in view.items():
        if isinstance(v, np.ndarray):
            assert own[k].dtype == v.dtype and not own[k].flags.writeable, k
            np.testing.assert_array_equal(own[k], v)
        else:
            assert own[k] == v, k
    np.testing.assert_array_equal(w.traj(1, copy=True), w.traj(1))
    assert w.traj(1, copy=True).base is None


def test_exception_whose_str_raises_or_is_huge_is_typed_exception():
    from evonav.rewards.runtime import check_output, error_from_exception

    class Nasty(Exception):
        def __str__(self):
            raise RuntimeError("no")

    e = error_from_exception(Nasty(), "")
    assert e.kind == "exception" and "Nasty" in e.message
    e = error_from_exception(ValueError("z" * 10_000_000), "")
    assert e.kind == "exception" and len(e.message) <= 300 and "characters" in e.detail

    class Huge(list):
        def __repr__(self):
            raise MemoryError

    with pytest.raises(CandidateError) as err:
        check_output(Huge([1.0] * 10), 1e6)
    assert err.value.kind == "wrong_type" and "length 10" in err.value.message
