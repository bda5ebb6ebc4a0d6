"""The sandbox worker process: started by :class:`evonav.rewards.sandbox.SandboxPool` as a fresh
``python -I`` interpreter in an empty directory. It is a small *fork server*: it keeps the episode
batches in memory and, for every candidate, forks a fresh child that confines itself
(:func:`evonav.rewards.confine.confine`: rlimits, network namespace, its slot's uid,
no-new-privs, Landlock, seccomp) **before** the candidate's source is executed, evaluates that one
candidate, answers and exits. No process ever runs two candidates, and whatever a candidate does
to its process (monkey-patching, memory writes, a segfault) dies with it.

The server itself never executes candidate code. It watches each child
(:mod:`evonav.rewards.childwatch`): a call that stays inside one C routine past the per-call
limit (no Python-level timer can interrupt it; the child's own CPU time, read from ``/proc``,
with a wall-clock backstop of ``wall_factor`` times the limit), an evaluation that sleeps past
``idle_s`` or runs past its wall-clock backstop is SIGKILLed and reported as ``timeout``; a
child that dies is a ``crash`` naming the signal. It reads at most a bounded reply from the
child and checks it before relaying, and replaces the reply's ``confinement`` by its own
measurement of the child from ``/proc``. As root, the server runs in a mount namespace of its
own with a capped tmpfs as the candidates' scratch
(:func:`~evonav.rewards.oskernel.private_scratch`).

Protocol (fd 0 in, a private dup of fd 1 out; fd 1 itself is pointed at stderr so nothing else
can write into the channel):

* parent -> worker: 8-byte big-endian length + pickle of a dict with ``"cmd"``. The parent is
  trusted; the worker unpickles.
* worker -> parent: 8-byte length of a JSON header, the header, 8-byte length of a binary
  payload, the payload (float64 rewards). No pickle flows back, so even a child taken over by
  its candidate cannot run code in the parent.

Commands: ``config`` (first message), ``load`` (an episode batch), ``eval`` (a candidate on a
loaded batch), ``states`` (a candidate on sample states), ``probe`` (a fixed list of real OS
escape attempts in a confined child, to verify the confinement), ``exit``.
"""

from __future__ import annotations

import json
import os
import pickle
import signal
import struct
import sys
import time
import warnings
from collections import OrderedDict
from typing import Any

from evonav.rewards import childwatch
from evonav.rewards._probe import probe  # imported before any child is confined
from evonav.rewards.childwatch import (CALL_GRACE_S, EVAL_GRACE_S,  # noqa: F401 - old names
                                       MAX_CHILD_HEADER, MAX_HEADER_DEPTH, WATCH_TICK_S,
                                       _cpu_seconds, _parse_reply)
from evonav.rewards.timers import WALL_FACTOR

_LEN = struct.Struct(">Q")
MAX_BATCHES = 2


# ----------------------------------------------------------------------------- framing
def read_exact(fd: int, n: int) -> bytes:
    chunks = []
    while n > 0:
        b = os.read(fd, min(n, 1 << 20))
        if not b:
            raise EOFError("channel closed")
        chunks.append(b)
        n -= len(b)
    return b"".join(chunks)


def write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        k = os.write(fd, view[: 1 << 20])
        view = view[k:]


def send_reply(fd: int, header: dict[str, Any], payload: bytes = b"") -> None:
    h = json.dumps(header).encode()
    write_all(fd, _LEN.pack(len(h)) + h + _LEN.pack(len(payload)) + payload)


class _Worker:
    def __init__(self, fd_in: int, fd_out: int) -> None:
        self.fd_in = fd_in
        self.fd_out = fd_out
        self.batches: OrderedDict[str, list[dict[str, Any]]] = OrderedDict()
        self.in_eval = False
        self.addr: Any = None
        self.probe_fd: int | None = None
        self.cfg: dict[str, Any] = {}
        self.scratch = os.path.abspath("scratch")

    # ------------------------------------------------------------------ setup (server)
    def setup(self, cfg: dict[str, Any]) -> dict[str, Any]:
        import numpy as np

        from evonav.rewards.confine import host_support
        from evonav.rewards.runtime import default_modules, set_recursion_limit

        warnings.simplefilter("ignore")
        np.seterr(all="ignore")
        self.modules = default_modules()
        from evonav.rewards.namespace import warm_up_numpy

        warm_up_numpy()
        set_recursion_limit(int(cfg.get("recursion_limit", 1000)))
        if cfg.get("test_skip_ast_check"):
            from evonav.rewards.validate import disable_checks_for_tests

            disable_checks_for_tests()
        self.cfg = dict(cfg)
        self.scratch = str(cfg.get("scratch") or self.scratch)
        os.makedirs(self.scratch, mode=0o700, exist_ok=True)
        from evonav.rewards.oskernel import private_scratch

        self.scratch_fs = private_scratch(self.scratch, float(cfg.get("scratch_mb") or 64.0),
                                          int(cfg.get("scratch_inodes") or 4096))
        if cfg.get("probe_file"):  # test only: a regular file opened before the confinement
            self.probe_fd = os.open(cfg["probe_file"], os.O_WRONLY | os.O_CREAT, 0o600)
        return {"ok": True, "pid": os.getpid(), "scratch": self.scratch_fs,
                "support": host_support(int(cfg.get("uid_base") or 0) or 300000)}

    def _on_xcpu(self, signum: int, frame: Any) -> None:
        from evonav.rewards.timers import CallTimeout

        if self.in_eval:
            self.in_eval = False
            raise CallTimeout("the evaluation used more than its CPU-time allowance")

    # ------------------------------------------------------------------ commands (server)
    def load(self, msg: dict[str, Any]) -> dict[str, Any]:
        from evonav.rewards.episodes import freeze_episode

        eps = [freeze_episode(e) for e in msg["episodes"]]
        self.batches[msg["key"]] = eps
        self.batches.move_to_end(msg["key"])
        while len(self.batches) > MAX_BATCHES:
            self.batches.popitem(last=False)
        return {"ok": True, "loaded": msg["key"]}

    def evaluate(self, msg: dict[str, Any]) -> tuple[dict[str, Any], bytes]:
        eps = self.batches.get(msg["key"])
        if eps is None:
            return {"ok": False, "need_load": True}, b""
        self.batches.move_to_end(msg["key"])
        expected = sum(int(e["robot_pos"].shape[0]) - 1 for e in eps)
        return self._fork(msg, expected, lambda: self._child_eval(msg, eps))

    def states(self, msg: dict[str, Any]) -> tuple[dict[str, Any], bytes]:
        return self._fork(msg, len(msg["states"]), lambda: self._child_states(msg))

    # ------------------------------------------------------------------ one child per candidate
    def _fork(self, msg: dict[str, Any], expected: int, body: Any) -> tuple[dict[str, Any], bytes]:
        """Run ``body`` in a fresh confined child; watch it; return its checked reply."""
        import mmap

        import numpy as np

        lim = msg.get("limits") or {}
        r, w = os.pipe()
        rr, rw = os.pipe()  # the child's confinement report, closed before candidate code
        beat_map = mmap.mmap(-1, 16)  # [wall start, CPU time at start] of the child's call
        beat = np.frombuffer(beat_map, dtype=np.float64)
        beat[:] = 0.0
        t0 = time.perf_counter()
        pid = os.fork()
        if pid == 0:  # ---- child
            code = 0
            try:
                os.close(r)
                os.close(rr)
                header, payload = self._child(msg, body, w, beat, rw)
                send_reply(w, header, payload)
            except BaseException:  # noqa: BLE001 - nothing may escape a child
                code = 70
            os._exit(code)
        os.close(w)
        os.close(rw)
        uid = self.cfg.get("uid")
        try:
            return childwatch.watch(pid, r, beat, lim, expected, t0, report_fd=rr,
                                    uid=int(uid) if uid is not None else None)
        finally:
            os.close(r)
            os.close(rr)
            del beat
            try:
                beat_map.close()
            except BufferError:  # pragma: no cover
                pass
            self._clean_scratch()

    def _child(self, msg: dict[str, Any], body: Any, w: int, beat: Any,
               rw: int) -> tuple[dict, bytes]:
        from evonav.rewards import oslimits
        from evonav.rewards.confine import confine

        signal.signal(signal.SIGXCPU, self._on_xcpu)
        null = os.open("/dev/null", os.O_RDONLY)
        os.dup2(null, 0)  # the parent's channel is not the candidate's
        os.close(null)
        try:
            os.close(self.fd_out)
        except OSError:
            pass
        self.addr = oslimits.AddressSpace()  # this process's own /proc/self/statm
        cfg = self.cfg
        uid = cfg.get("uid")
        keep = {w, rw, self.addr.fd} | ({self.probe_fd} if self.probe_fd is not None else set())
        if cfg.get("bench_no_confine"):  # benchmarks/reward_calls.py only: the unconfined cost
            os.close(rw)
            self.beat = beat
            header, payload = body()
            header["confinement"] = {"active": [], "missing": ["all (benchmark)"], "notes": [],
                                     "seconds": 0.0}
            return header, payload
        report = confine(require=str(cfg.get("require", "auto")),
                         uid=int(uid) if uid is not None else None, write_dirs=[self.scratch],
                         memory_cap_mb=cfg.get("memory_cap_mb"), fsize_mb=0.0,
                         spare_fds=int(cfg.get("test_spare_fds", 0)), keep_fds=keep)
        try:  # before any candidate code: the server measures the process when this arrives
            write_all(rw, json.dumps(report.to_dict()).encode()[:childwatch.MAX_REPORT])
        except OSError:
            pass
        os.dup2(0, rw)  # closes the report pipe and keeps its slot filled (no free descriptor)
        self.beat = beat
        return body()

    def _clean_scratch(self) -> None:
        import shutil

        for n in os.listdir(self.scratch):
            p = os.path.join(self.scratch, n)
            if os.path.isdir(p) and not os.path.islink(p):
                shutil.rmtree(p, ignore_errors=True)
            else:
                try:
                    os.unlink(p)
                except OSError:
                    pass

    # ------------------------------------------------------------------ inside the child
    def _run(self, msg: dict[str, Any], body: Any) -> tuple[dict[str, Any], bytes]:
        import numpy as np

        from evonav.rewards import oslimits
        from evonav.rewards.errors import CandidateError
        from evonav.rewards.runtime import compile_candidate, error_from_exception
        from evonav.rewards.timers import CallTimeout, TickTimer

        lim = msg["limits"]
        np.seterr(all="ignore")
        t0 = time.perf_counter()
        calls = 0
        header: dict[str, Any]
        payload = b""
        try:
            # soft and hard: the candidate cannot raise them (the child never needs more)
            oslimits.set_memory_allowance(float(lim["memory_mb"]), self.addr.mb(), hard=True)
            oslimits.set_cpu_allowance(float(lim["cpu_s"]), hard=True)
            self.in_eval = True
            with TickTimer(float(lim["call_timeout_s"]), float(lim["eval_timeout_s"]),
                           beat=self.beat, wall_factor=float(lim.get("wall_factor", WALL_FACTOR))
                           ) as timer:
                timer.phase = "executing the module body (imports and constants)"
                timer.start_call()
                fn = compile_candidate(msg["source"], msg["func_name"], self.modules)
                timer.end_call()
                timer.phase = "a single reward call"
                arrays, calls, lengths = body(fn, timer)
            self.in_eval = False
            header = {"ok": True, "calls": calls, "lengths": lengths}
            payload = b"".join(a.tobytes() for a in arrays)
        except CandidateError as e:
            header = {"ok": False, "error": e.to_dict(), "calls": calls}
        except CallTimeout as e:
            header = {"ok": False, "calls": calls,
                      "error": CandidateError("timeout", str(e)).to_dict()}
        except BaseException as e:  # noqa: BLE001
            header = {"ok": False, "calls": calls,
                      "error": error_from_exception(e, msg.get("source", "")).to_dict()}
        finally:
            self.in_eval = False
        header["seconds"] = time.perf_counter() - t0
        return header, payload

    def _child_eval(self, msg: dict[str, Any], eps: Any) -> tuple[dict[str, Any], bytes]:
        from evonav.rewards.runtime import run_episodes

        max_abs = float(msg["limits"]["max_abs_reward"])

        def body(fn: Any, timer: Any) -> tuple[list[Any], int, list[int]]:
            arrays, calls = run_episodes(fn, msg["source"], eps, max_abs, timer)
            return arrays, calls, [int(a.shape[0]) for a in arrays]

        return self._run(msg, body)

    def _child_states(self, msg: dict[str, Any]) -> tuple[dict[str, Any], bytes]:
        from evonav.rewards.interface import make_inst, make_traj
        from evonav.rewards.runtime import run_states

        st = [(make_inst(**kw), make_traj(tr)) for kw, tr in msg["states"]]
        max_abs = float(msg["limits"]["max_abs_reward"])

        def body(fn: Any, timer: Any) -> tuple[list[Any], int, list[int]]:
            r, calls = run_states(fn, msg["source"], st, max_abs, timer)
            return [r], calls, [int(r.shape[0])]

        return self._run(msg, body)

    def _child_probe(self, msg: dict[str, Any]) -> tuple[dict[str, Any], bytes]:
        return {"ok": True, "probe": probe(msg, self.addr, self.probe_fd, self.scratch)}, b""

    def serve(self) -> None:
        while True:
            try:
                n = _LEN.unpack(read_exact(self.fd_in, 8))[0]
                msg = pickle.loads(read_exact(self.fd_in, n))
            except EOFError:
                return
            cmd = msg.get("cmd")
            payload = b""
            if cmd == "config":
                header = self.setup(msg)
            elif cmd == "load":
                header = self.load(msg)
            elif cmd == "eval":
                header, payload = self.evaluate(msg)
            elif cmd == "states":
                header, payload = self.states(msg)
            elif cmd == "probe":
                header, _ = self._fork(msg, 0, lambda: self._child_probe(msg))
            elif cmd == "exit":
                send_reply(self.fd_out, {"ok": True})
                return
            else:
                header = {"ok": False, "error": {"kind": "crash",
                                                 "message": f"unknown command {cmd!r}"}}
            send_reply(self.fd_out, header, payload)


def main() -> None:
    """Entry point of the worker process."""
    fd_in = 0
    fd_out = os.dup(1)
    os.dup2(2, 1)  # stray prints go to stderr, never into the channel
    sys.stdout = os.fdopen(1, "w", closefd=False)
    os.set_inheritable(fd_out, False)
    _Worker(fd_in, fd_out).serve()


if __name__ == "__main__":  # pragma: no cover
    main()
