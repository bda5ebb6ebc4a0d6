"""The Stage I fork server's watch over one candidate child (server side; the server never runs
candidate code): :func:`watch` reads the child's reply under its limits and returns it checked.

What ends a child, and who measures it (none of it is the child's word except the heartbeat):

* a call stuck in one C routine past ``call_timeout_s + CALL_GRACE_S`` of the child's CPU time
  (``/proc/<pid>/stat``), or past its wall-clock backstop. Call boundaries come from the
  child's heartbeat (a private page per child), so a candidate that took over its process can
  switch this watchdog off for itself; what it cannot lift is below;
* **sleeping** (waiting without computing, not starved) for more than ``idle_s`` in total:
  wall-clock time minus the child's CPU time minus its run-queue wait, from
  ``/proc/<pid>/schedstat`` -- so a starved child on a busy machine is not charged, and one
  that waits delays its generation by at most ``idle_s`` (+ a tick), not the backstop;
* the evaluation's wall-clock backstop (``wall_factor * eval_timeout_s``) and the kernel's hard
  ``RLIMIT_CPU`` (``cpu_s``, set soft and hard in the child);
* a reply larger than its cap.

The child's confinement is measured here from outside (:func:`evonav.rewards.procinfo.measure`)
as soon as its pre-candidate report arrives on a pipe it closes before candidate code runs; the
reply's ``confinement`` is replaced by that measurement (:func:`procinfo.protections`).
"""

from __future__ import annotations

import json
import os
import select
import signal
import struct
import time
from typing import Any

from evonav.untrusted import json_depth_ok
from evonav.rewards.timers import WALL_FACTOR

_LEN = struct.Struct(">Q")

#: Seconds past ``call_timeout_s`` (CPU) before the server kills a child stuck in one call (the
#: child's own timer answers first for Python-level loops, with the candidate's line).
CALL_GRACE_S = 0.5
#: Seconds past the wall-clock backstop (``wall_factor * eval_timeout_s``) before the server
#: kills a child (its CPU time is capped by RLIMIT_CPU, ``cpu_s``).
EVAL_GRACE_S = 1.0
WATCH_TICK_S = 0.05
_CLK_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
#: Largest JSON header a child may send (bytes); nesting deeper than this is malformed.
MAX_CHILD_HEADER = 1 << 20
MAX_HEADER_DEPTH = 8
#: Largest pre-candidate confinement report read from a child (bytes).
MAX_REPORT = 1 << 16


def _cpu_seconds(pid: int) -> float | None:
    """User + system CPU seconds of process ``pid`` (``/proc/<pid>/stat``; None if unreadable)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            fields = f.read().rsplit(b")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / _CLK_TCK
    except (OSError, IndexError, ValueError):
        return None


def _busy_seconds(pid: int) -> float | None:
    """Seconds process ``pid`` ran or waited to run (``/proc/<pid>/schedstat``: time on a CPU +
    time on a run queue); None when the kernel does not offer it."""
    try:
        with open(f"/proc/{pid}/schedstat", "rb") as f:
            run_ns, wait_ns = f.read().split()[:2]
        return (int(run_ns) + int(wait_ns)) / 1e9
    except (OSError, ValueError):
        return None


def _reap(pid: int, deadline: float) -> int:
    """Wait for a child that closed its pipe; one that lingers past ``deadline`` is killed."""
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            return status
        if time.perf_counter() > deadline:
            os.kill(pid, signal.SIGKILL)
            return os.waitpid(pid, 0)[1]
        time.sleep(0.005)


def _signame(sig: int) -> str:
    try:
        return signal.Signals(sig).name
    except ValueError:
        return f"signal {sig}"


def _fail(kind: str, message: str, secs: float) -> dict[str, Any]:
    return {"ok": False, "calls": 0, "seconds": secs,
            "error": {"kind": kind, "message": message, "detail": ""}}


def _parse_reply(buf: bytes, expected: int) -> tuple[dict[str, Any], bytes] | None:
    """A child's complete reply, checked (sizes, JSON, nesting); None when malformed."""
    if len(buf) < 16:
        return None
    hn = _LEN.unpack(buf[:8])[0]
    if hn > MAX_CHILD_HEADER or len(buf) < 16 + hn:
        return None
    pn = _LEN.unpack(buf[8 + hn:16 + hn])[0]
    if pn > 8 * expected or len(buf) != 16 + hn + pn:
        return None
    raw = buf[8:8 + hn]
    if raw.count(b"[") + raw.count(b"{") > 10_000:
        return None
    try:
        header = json.loads(raw)
    except (ValueError, RecursionError):
        return None
    if not isinstance(header, dict) or not json_depth_ok(header, MAX_HEADER_DEPTH):
        return None
    return header, buf[16 + hn:]


class _Report:
    """The child's pre-candidate report pipe and the server's measurement of the child."""

    def __init__(self, fd: int | None, pid: int, uid: int | None) -> None:
        self.fd, self.pid, self.uid = fd, pid, uid
        self.buf = b""
        self.measured: dict[str, Any] | None = None

    def pump(self) -> None:
        if self.fd is None:
            return
        try:
            b = os.read(self.fd, MAX_REPORT + 1 - len(self.buf))
        except BlockingIOError:
            return
        except OSError:
            b = b""
        self.buf += b
        if not b or len(self.buf) > MAX_REPORT:
            self.fd = None  # EOF: the child closed it before any candidate code ran
            if self.measured is None:
                from evonav.rewards.procinfo import measure

                self.measured = measure(self.pid, expect_uid=self.uid)

    def record(self) -> dict[str, Any] | None:
        from evonav.rewards.confine import LAYERS
        from evonav.rewards.procinfo import protections

        if self.measured is None:
            return None
        try:
            before = json.loads(self.buf) if len(self.buf) <= MAX_REPORT else None
        except (ValueError, RecursionError):
            before = None
        return protections(self.measured, before if isinstance(before, dict) else None, LAYERS)


def watch(pid: int, r: int, beat: Any, lim: dict[str, Any], expected: int, t0: float,
          report_fd: int | None = None, uid: int | None = None) -> tuple[dict[str, Any], bytes]:
    """Read child ``pid``'s reply from ``r`` under its limits (module docstring)."""
    call_s = float(lim.get("call_timeout_s", 1.0))
    eval_s = float(lim.get("eval_timeout_s", 300.0))
    factor = float(lim.get("wall_factor", WALL_FACTOR))
    idle_s = float(lim.get("idle_s") or eval_s)
    call_cpu_limit = call_s + CALL_GRACE_S
    call_wall_limit = call_s * factor + CALL_GRACE_S
    eval_end = t0 + eval_s * factor + EVAL_GRACE_S
    cap = 16 + MAX_CHILD_HEADER + 8 * int(expected)
    rep = _Report(report_fd, pid, uid)
    if report_fd is not None:
        os.set_blocking(report_fd, False)
    buf = bytearray()
    killed = ""
    last_cpu = 0.0
    while True:
        fds = [r] + ([rep.fd] if rep.fd is not None else [])
        ready, _, _ = select.select(fds, [], [], WATCH_TICK_S)
        if rep.fd is not None and rep.fd in ready:
            rep.pump()
        if r in ready:
            b = os.read(r, 1 << 20)
            if not b:
                break
            buf += b
            if len(buf) > cap:
                killed = "oversized"
                os.kill(pid, signal.SIGKILL)
                break
            continue
        now = time.perf_counter()
        cs, cc = float(beat[0]), float(beat[1])
        cpu = _cpu_seconds(pid)
        last_cpu = cpu if cpu is not None else last_cpu
        if cs > 0:  # a call is running: charge it its own CPU time, with a wall backstop
            if cpu is not None and cpu - cc > call_cpu_limit:
                killed = "call"
            elif now - cs > call_wall_limit:
                killed = "call_wall"
        busy = _busy_seconds(pid)
        if not killed and busy is not None and (now - t0) - busy > idle_s:
            killed = "idle"
        if not killed and now > eval_end:
            killed = "eval"
        if killed:
            os.kill(pid, signal.SIGKILL)
            break
    rep.pump()
    if not killed and last_cpu >= float(lim.get("cpu_s") or float("inf")) - 2 * WATCH_TICK_S:
        killed = "cpu"  # at its RLIMIT_CPU: the kernel's SIGXCPU / SIGKILL, not a crash
    header, payload = _verdict(killed, pid, buf, expected, eval_end, t0, call_s, eval_s, factor,
                               idle_s)
    conf = rep.record()
    if conf is not None:
        header["confinement"] = conf
    else:
        header.pop("confinement", None)  # never the child's own word
    return header, payload


def _verdict(killed: str, pid: int, buf: bytearray, expected: int, eval_end: float, t0: float,
             call_s: float, eval_s: float, factor: float, idle_s: float
             ) -> tuple[dict[str, Any], bytes]:
    status = _reap(pid, eval_end)
    secs = time.perf_counter() - t0
    if killed == "call":
        return _fail("timeout", f"a single reward call ran longer than {call_s:g} s of CPU "
                     "time inside one C routine; its process was killed", secs), b""
    if killed == "call_wall":
        return _fail("timeout", f"a single reward call ran longer than {call_s * factor:g} s "
                     "of wall-clock time inside one C routine (it waited without computing); "
                     "its process was killed", secs), b""
    if killed == "idle":
        return _fail("timeout", f"the evaluation waited without computing for more than "
                     f"{idle_s:g} s in total; its process was killed", secs), b""
    if killed == "eval":
        return _fail("timeout", f"the evaluation did not finish within its wall-clock "
                     f"budget of {eval_s * factor:g} s; its process was killed", secs), b""
    if killed == "cpu" and _parse_reply(bytes(buf), expected) is None:
        return _fail("timeout", "the evaluation used more than its CPU-time allowance (the "
                     "kernel's hard limit ended it)", secs), b""
    if killed == "oversized":
        return _fail("crash", "the candidate's process sent an oversized reply", secs), b""
    parsed = _parse_reply(bytes(buf), expected)
    if parsed is not None:
        return parsed
    if os.WIFSIGNALED(status):
        sig = os.WTERMSIG(status)
        if sig == signal.SIGXCPU:
            return _fail("timeout", "the evaluation used more than its CPU-time allowance",
                         secs), b""
        return _fail("crash", f"the candidate's process died with {_signame(sig)}", secs), b""
    code = os.WEXITSTATUS(status) if os.WIFEXITED(status) else -1
    return _fail("crash", f"the candidate's process exited with status {code} without an "
                 "answer", secs), b""


__all__ = ["watch", "CALL_GRACE_S", "EVAL_GRACE_S", "WATCH_TICK_S", "MAX_CHILD_HEADER",
           "MAX_HEADER_DEPTH", "_cpu_seconds", "_busy_seconds", "_parse_reply"]
