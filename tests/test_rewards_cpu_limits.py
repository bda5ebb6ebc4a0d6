"""The sandbox's time limits count the candidate's own CPU time, with wall-clock backstops: a
candidate that is only waiting (here: sleeping, as a process starved by a busy machine waits)
is not failed, one that computes past its limit is, and one that waits past the backstop is."""

from __future__ import annotations

import os
import signal
import time

import pytest

from evonav.rewards import EpisodeBatch, SandboxLimits, SandboxPool, synthetic_episode
from evonav.rewards._worker import _cpu_seconds
from evonav.rewards.loader import Candidate
from evonav.rewards.timers import CallTimeout, OneShotTimer, TickTimer
from tests.hostile_targets import ESCAPE


def _spin(seconds: float) -> None:
    end = time.process_time() + seconds
    while time.process_time() < end:
        pass


def test_tick_timer_charges_cpu_not_waiting():
    with TickTimer(call_timeout_s=0.1, eval_timeout_s=5.0, wall_factor=10.0) as tt:
        tt.start_call()
        time.sleep(0.3)  # three times the limit in wall-clock time, no CPU: not a timeout
        tt.end_call()
        tt.start_call()
        with pytest.raises(CallTimeout, match="of CPU time"):
            _spin(2.0)
    assert signal.getitimer(signal.ITIMER_REAL) == (0.0, 0.0)


def test_tick_timer_wall_clock_backstop():
    with pytest.raises(CallTimeout, match="wall-clock"):
        with TickTimer(call_timeout_s=0.05, eval_timeout_s=5.0, wall_factor=4.0) as tt:
            tt.start_call()
            time.sleep(2.0)  # waits past 4 x 0.05 s


def test_tick_timer_evaluation_budget_is_cpu_time():
    with TickTimer(call_timeout_s=1.0, eval_timeout_s=0.2, wall_factor=10.0) as tt:
        time.sleep(0.4)  # twice the budget, waiting
        with pytest.raises(CallTimeout, match="budget of 0.2 s of CPU time"):
            _spin(2.0)


def test_one_shot_timer_charges_cpu_not_waiting():
    t = OneShotTimer(0.1, wall_factor=10.0)
    try:
        t.arm()
        time.sleep(0.3)
        t.disarm()
        with pytest.raises(CallTimeout, match="of CPU time$"):
            t.arm()
            _spin(2.0)
        t.disarm()
        with pytest.raises(CallTimeout, match="wall-clock"):
            t.arm()
            time.sleep(3.0)  # past the 1 s backstop
    finally:
        t.uninstall()
    assert signal.getitimer(signal.ITIMER_PROF) == (0.0, 0.0)
    assert signal.getitimer(signal.ITIMER_REAL) == (0.0, 0.0)


def test_cpu_seconds_reads_proc():
    before = _cpu_seconds(os.getpid())
    assert before is not None and before >= 0
    _spin(0.1)
    assert _cpu_seconds(os.getpid()) >= before + 0.05
    assert _cpu_seconds(2 ** 30) is None


# The AST allowlist would refuse `time`; switched off (a test-only limit), the candidate reaches
# time.sleep as hostile code could. Both the child's timer and the server's watchdog must leave
# a waiting call alone and still end one that waits past the backstop.
_SLEEPER = ESCAPE + '''_time = _imp("time")

def compute_reward(inst, traj):
    _time.sleep({s})
    return 0.0
'''


@pytest.fixture(scope="module")
def batch():
    return EpisodeBatch.from_records([synthetic_episode(1, steps=3, humans=2,
                                                        stop_at_outcome=False)])


def test_pool_does_not_fail_a_waiting_candidate_and_ends_a_hung_one(batch):
    lim = SandboxLimits(memory_mb=256, call_timeout_s=0.2, eval_timeout_s=2.0, wall_factor=5.0,
                        kill_grace_s=2.0, test_skip_ast_check=True)
    with SandboxPool(workers=1, limits=lim) as p:
        res = p.evaluate(Candidate(_SLEEPER.format(s=0.5), "compute_reward"), batch)
        # each call waits 2.5 x its CPU limit; the evaluation as a whole 0.75 x its budget
        assert res.ok, res.error
        assert res.seconds > 3 * 0.5 - 0.1
        t0 = time.perf_counter()
        res = p.evaluate(Candidate(_SLEEPER.format(s=60), "compute_reward"), batch)
        assert res.error.kind == "timeout" and "wall-clock" in res.error.message, res.error
        assert time.perf_counter() - t0 < 15.0  # the 1 s backstop, not the 60 s sleep
