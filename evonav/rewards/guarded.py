"""A candidate reward run inside the *current* process: :class:`GuardedReward`, the reward hook
of RL training (the simulator calls it every step). The process itself is confined first
(:func:`evonav.rl.confinement.confine_training`, or
:func:`~evonav.rewards.sandbox_limits.apply_process_limits`); this adds the Python-level layers:
the AST check, restricted builtins and curated modules, a per-call timer, a kernel CPU timer
against calls stuck in C code (:data:`HARD_CALL_GRACE_S`), private copies of the state, and the
output checks.
"""

from __future__ import annotations

import signal
import threading
from types import FunctionType
from typing import Any, Mapping

import numpy as np

from evonav.rewards import confine as confine_mod
from evonav.rewards.episodes import private_copy
from evonav.rewards.errors import CandidateError
from evonav.rewards.loader import Candidate, load_candidate
from evonav.rewards.runtime import (check_output, compile_candidate, default_modules,
                                    error_from_exception)
from evonav.rewards.sandbox_limits import SandboxLimits
from evonav.rewards.timers import CallTimeout, OneShotTimer

#: CPU seconds past ``call_timeout_s`` after which a confined process running a
#: :class:`GuardedReward` call is terminated by SIGVTALRM (see ``rl.workers``: typed timeout).
HARD_CALL_GRACE_S = 1.0


class GuardedReward:
    """A candidate compiled into the *current* process with the Python-level protections.

    Use it where a candidate must run inside another loop (the simulator's reward hook during
    RL training) and the process itself is already confined with :func:`apply_process_limits`.
    It re-runs the AST check, executes the source with restricted builtins and the curated
    modules, limits each call's wall-clock time with a one-shot SIGALRM timer (main thread
    only; elsewhere ``timed`` is False and the process limits are the only backstop) and
    checks every output.

    Args:
        cand: the candidate (or raw text to load).
        limits: uses ``call_timeout_s`` and ``max_abs_reward``.

    Raises:
        CandidateError: at construction (load-time kinds, or module body failures) and from
            ``__call__`` (run-time kinds).
    """

    def __init__(self, cand: Candidate | str, limits: SandboxLimits | None = None) -> None:
        self.candidate = load_candidate(cand) if isinstance(cand, str) else cand
        self.limits = limits or SandboxLimits()
        self.timed = threading.current_thread() is threading.main_thread()
        self.fn: FunctionType = compile_candidate(
            self.candidate.source, self.candidate.func_name, default_modules(),
            timeout_s=self.limits.call_timeout_s if self.timed else None)
        self._timer = (OneShotTimer(self.limits.call_timeout_s,
                                    wall_factor=self.limits.wall_factor) if self.timed else None)
        # in a confined process, a call stuck in one C routine (no Python-level timer can stop
        # it) is ended by the kernel: SIGVTALRM (default action: terminate) after this much CPU
        self._hard_s = (float(self.limits.call_timeout_s) + HARD_CALL_GRACE_S
                        if self.timed and confine_mod.is_confined() else 0.0)
        self._max_abs = float(self.limits.max_abs_reward)
        self.calls = 0

    def __call__(self, inst: Mapping[str, Any], traj: np.ndarray) -> float:
        """The reward for one state (see :mod:`evonav.rewards.interface`); the candidate gets
        private copies of ``inst`` and ``traj``, never the caller's arrays."""
        return self._run(inst, traj, True)

    def call_owned(self, inst: Mapping[str, Any], traj: np.ndarray) -> float:
        """:meth:`__call__` for a state the caller has already copied for this call: every array
        of ``inst`` and ``traj`` must be read-only and share no memory with anything the caller
        keeps (what the simulator's ``world.inst(b, copy=True)`` / ``world.traj(b, copy=True)``
        give; the simulator's Python-reward adapter uses this). Saves the second copy."""
        return self._run(inst, traj, False)

    def _run(self, inst: Mapping[str, Any], traj: np.ndarray, copy: bool) -> float:
        t = self._timer
        try:
            if t is not None:
                t.arm()
            if copy:
                inst, traj = private_copy(inst, traj)  # never the simulator's own arrays
            if self._hard_s:
                signal.setitimer(signal.ITIMER_VIRTUAL, self._hard_s)
            try:
                v = self.fn(inst, traj)
            finally:
                if self._hard_s:
                    signal.setitimer(signal.ITIMER_VIRTUAL, 0)
                if t is not None:
                    t.disarm()
        except (Exception, CallTimeout) as e:
            raise error_from_exception(e, self.candidate.source, f"call {self.calls + 1}") from None
        self.calls += 1
        try:
            return check_output(v, self._max_abs)
        except CandidateError as e:
            raise CandidateError(e.kind, f"{e.message} (call {self.calls})", e.detail) from None

    def close(self) -> None:
        """Restore the previous SIGALRM handler."""
        if self._timer is not None:
            self._timer.uninstall()


__all__ = ["GuardedReward", "HARD_CALL_GRACE_S"]
