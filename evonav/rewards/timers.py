"""Time limits for running candidate code in the current process: :class:`OneShotTimer` (one
call; the training path) and :class:`TickTimer` (many short calls; the sandbox worker). Both
count the process's own CPU time, so a machine busy with other work does not fail a candidate,
and both have a wall-clock backstop ``wall_factor`` times as long for code that waits without
computing. A limit that runs out raises :class:`CallTimeout` inside the running Python code.
"""

from __future__ import annotations

import signal
import time
from typing import Any


class CallTimeout(BaseException):
    """Raised inside a candidate by the timer when a call or an evaluation runs too long.

    Derives from BaseException so ``except Exception`` in a candidate cannot swallow it (bare
    ``except`` and ``except BaseException`` are rejected by the validator).
    """


#: Default ratio of the wall-clock backstop to a CPU-time limit (:class:`OneShotTimer`,
#: :class:`TickTimer`, ``SandboxLimits.wall_factor``). The limits count the candidate's own CPU
#: time, so a machine busy with other work does not fail a candidate; the backstop still ends
#: code that waits without computing.
WALL_FACTOR = 10.0


class OneShotTimer:
    """Per-call limit on the calling process's CPU time (``ITIMER_PROF``, SIGPROF), with a
    wall-clock backstop of ``wall_factor`` times as long (``ITIMER_REAL``, SIGALRM).

    ``arm()`` before the call, ``disarm()`` after; when either runs out :class:`CallTimeout` is
    raised inside whatever Python code is running. The handlers are installed on the first
    ``arm()`` and stay until :meth:`uninstall` (which restores the previous ones), so a use
    costs four ``setitimer`` system calls (a few us). Only usable in the main thread.
    """

    def __init__(self, timeout_s: float, message: str | None = None,
                 wall_factor: float = WALL_FACTOR) -> None:
        if not timeout_s > 0:
            raise ValueError(f"timeout_s must be > 0, got {timeout_s}")
        if not wall_factor >= 1:
            raise ValueError(f"wall_factor must be >= 1, got {wall_factor}")
        self.timeout_s = float(timeout_s)
        self.wall_s = float(timeout_s) * float(wall_factor)
        self.message = message or f"a single reward call took longer than {timeout_s:g} s"
        self._old: dict[int, Any] = {}
        self._armed = False

    def _handler(self, signum: int, frame: Any) -> None:
        if self._armed:
            self._armed = False
            if signum == signal.SIGPROF:
                raise CallTimeout(self.message + " of CPU time")
            raise CallTimeout(f"{self.message} of CPU time, or {self.wall_s:g} s of wall-clock "
                              "time (it waited without computing)")

    def install(self) -> None:
        if not self._old:
            for sig in (signal.SIGPROF, signal.SIGALRM):
                self._old[sig] = signal.signal(sig, self._handler)

    def uninstall(self) -> None:
        self.disarm()
        for sig, old in self._old.items():
            signal.signal(sig, old if old is not None else signal.SIG_DFL)
        self._old = {}

    def arm(self) -> None:
        if not self._old:
            self.install()
        self._armed = True
        signal.setitimer(signal.ITIMER_PROF, self.timeout_s)
        signal.setitimer(signal.ITIMER_REAL, self.wall_s)

    def disarm(self) -> None:
        self._armed = False
        signal.setitimer(signal.ITIMER_PROF, 0)
        signal.setitimer(signal.ITIMER_REAL, 0)


class TickTimer:
    """Per-call and per-evaluation limits on the process's CPU time, checked by a periodic
    SIGALRM tick, with wall-clock backstops ``wall_factor`` times as long.

    Cheaper than :class:`OneShotTimer` for many short calls: the caller calls
    :meth:`start_call` before each call and :meth:`end_call` after (or writes
    ``timer.call_start = time.perf_counter()`` itself, which checks only the wall-clock
    backstop); a handler that runs every ``tick_s`` raises :class:`CallTimeout` when the current
    call or the whole evaluation is over its limit. CPU time is ``time.process_time()`` of this
    process: a candidate that is merely waiting for a busy CPU is not charged. Meant for the
    sandbox worker, whose main thread is ours.
    """

    def __init__(self, call_timeout_s: float, eval_timeout_s: float, beat: Any = None,
                 wall_factor: float = WALL_FACTOR) -> None:
        #: optional shared float64[2] read by the worker's watchdog: wall-clock start and
        #: process CPU time at the start of the running call (0 = no call running)
        self.beat = beat
        self.call_timeout_s = float(call_timeout_s)
        self.eval_timeout_s = float(eval_timeout_s)
        self.wall_factor = float(wall_factor)
        if not self.wall_factor >= 1:
            raise ValueError(f"wall_factor must be >= 1, got {wall_factor}")
        self.tick_s = max(0.005, min(0.05, self.call_timeout_s / 4))
        self.call_start: float | None = None
        self.call_cpu: float | None = None
        self.phase = "a single reward call"
        self._cpu0 = 0.0
        self._end = 0.0
        self._armed = False
        self._old: Any = None

    def _handler(self, signum: int, frame: Any) -> None:
        if not self._armed:
            return
        now = time.perf_counter()
        cpu = time.process_time()
        cs, cc = self.call_start, self.call_cpu
        if cc is not None and cpu - cc > self.call_timeout_s:
            self._armed = False
            raise CallTimeout(f"{self.phase} took longer than {self.call_timeout_s:g} s of CPU "
                              "time")
        if cs is not None and now - cs > self.call_timeout_s * self.wall_factor:
            self._armed = False
            raise CallTimeout(f"{self.phase} took longer than "
                              f"{self.call_timeout_s * self.wall_factor:g} s of wall-clock time "
                              "(it waited without computing)")
        if cpu - self._cpu0 > self.eval_timeout_s:
            self._armed = False
            raise CallTimeout(f"the evaluation took longer than its budget of "
                              f"{self.eval_timeout_s:g} s of CPU time")
        if now > self._end:
            self._armed = False
            raise CallTimeout(f"the evaluation took longer than its wall-clock budget of "
                              f"{self.eval_timeout_s * self.wall_factor:g} s")

    def start_call(self) -> None:
        """Mark the start of a call (also in the shared ``beat`` that the worker's watchdog
        reads: a call stuck in C code past the limit gets its process killed)."""
        t = time.perf_counter()
        c = time.process_time()
        self.call_start = t
        self.call_cpu = c
        if self.beat is not None:
            self.beat[1] = c
            self.beat[0] = t

    def end_call(self) -> None:
        self.call_start = None
        self.call_cpu = None
        if self.beat is not None:
            self.beat[0] = 0.0

    def __enter__(self) -> "TickTimer":
        self._old = signal.signal(signal.SIGALRM, self._handler)
        self._cpu0 = time.process_time()
        self._end = time.perf_counter() + self.eval_timeout_s * self.wall_factor
        self._armed = True
        signal.setitimer(signal.ITIMER_REAL, self.tick_s, self.tick_s)
        return self

    def __exit__(self, *exc: Any) -> None:
        self._armed = False
        signal.setitimer(signal.ITIMER_REAL, 0)
        if self._old is not None:
            signal.signal(signal.SIGALRM, self._old)
            self._old = None
