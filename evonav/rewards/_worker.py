"""The sandbox worker process: started by :class:`evonav.rewards.sandbox.SandboxPool` as a fresh
``python -I`` interpreter in an empty directory, it confines itself
(:func:`evonav.rewards.oslimits.apply_process_limits`) and then evaluates candidates on
episode batches it keeps in memory.

Protocol (fd 0 in, a private dup of fd 1 out; fd 1 itself is pointed at stderr so nothing else
can write into the channel):

* parent -> worker: 8-byte big-endian length + pickle of a dict with ``"cmd"``. The parent is
  trusted; the worker unpickles.
* worker -> parent: 8-byte length of a JSON header, the header, 8-byte length of a binary
  payload, the payload (float64 rewards). No pickle flows back, so even a worker taken over by
  its candidate cannot run code in the parent.

Commands: ``config`` (first message), ``load`` (an episode batch), ``eval`` (a candidate on a
loaded batch), ``states`` (a candidate on sample states), ``probe`` (a fixed list of real OS
escape attempts, to verify the limits), ``exit``.
"""

from __future__ import annotations

import errno
import json
import os
import pickle
import resource
import signal
import socket
import struct
import sys
import time
import warnings
from collections import OrderedDict
from typing import Any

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

    # ------------------------------------------------------------------ setup
    def setup(self, cfg: dict[str, Any]) -> dict[str, Any]:
        import numpy as np

        from evonav.rewards import oslimits
        from evonav.rewards.runtime import default_modules, set_recursion_limit

        warnings.simplefilter("ignore")
        np.seterr(all="ignore")
        self.modules = default_modules()
        from evonav.rewards.namespace import warm_up_numpy

        warm_up_numpy()
        self.addr = oslimits.AddressSpace()
        set_recursion_limit(int(cfg.get("recursion_limit", 1000)))
        signal.signal(signal.SIGXCPU, self._on_xcpu)
        if cfg.get("probe_file"):  # test only: a regular file opened before the limits
            self.probe_fd = os.open(cfg["probe_file"], os.O_WRONLY | os.O_CREAT, 0o600)
        report = oslimits.apply_process_limits(
            memory_mb=None, cpu_s=None, memory_cap_mb=cfg.get("memory_cap_mb"),
            drop_privileges=bool(cfg.get("drop_privileges", True)))
        return {"ok": True, "pid": os.getpid(), "limits": report.to_dict()}

    def _on_xcpu(self, signum: int, frame: Any) -> None:
        from evonav.rewards.runtime import CallTimeout

        if self.in_eval:
            self.in_eval = False
            raise CallTimeout("the evaluation used more than its CPU-time allowance")

    # ------------------------------------------------------------------ commands
    def load(self, msg: dict[str, Any]) -> dict[str, Any]:
        from evonav.rewards import oslimits
        from evonav.rewards.episodes import freeze_episode

        oslimits.lift_memory_allowance()
        eps = [freeze_episode(e) for e in msg["episodes"]]
        self.batches[msg["key"]] = eps
        self.batches.move_to_end(msg["key"])
        while len(self.batches) > MAX_BATCHES:
            self.batches.popitem(last=False)
        return {"ok": True, "loaded": msg["key"]}

    def _run(self, msg: dict[str, Any], body: Any) -> tuple[dict[str, Any], bytes]:
        import numpy as np

        from evonav.rewards import oslimits
        from evonav.rewards.errors import CandidateError
        from evonav.rewards.runtime import (CallTimeout, TickTimer, compile_candidate,
                                            error_from_exception)

        lim = msg["limits"]
        np.seterr(all="ignore")
        t0 = time.perf_counter()
        calls = 0
        header: dict[str, Any]
        payload = b""
        try:
            oslimits.set_memory_allowance(float(lim["memory_mb"]), self.addr.mb())
            oslimits.set_cpu_allowance(float(lim["cpu_s"]))
            self.in_eval = True
            with TickTimer(float(lim["call_timeout_s"]), float(lim["eval_timeout_s"])) as timer:
                timer.phase = "executing the module body (imports and constants)"
                timer.call_start = time.perf_counter()
                fn = compile_candidate(msg["source"], msg["func_name"], self.modules)
                timer.call_start = None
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
            oslimits.set_cpu_allowance(None)
            oslimits.lift_memory_allowance()
        header["seconds"] = time.perf_counter() - t0
        return header, payload

    def evaluate(self, msg: dict[str, Any]) -> tuple[dict[str, Any], bytes]:
        from evonav.rewards.runtime import run_episodes

        eps = self.batches.get(msg["key"])
        if eps is None:
            return {"ok": False, "need_load": True}, b""
        self.batches.move_to_end(msg["key"])
        max_abs = float(msg["limits"]["max_abs_reward"])

        def body(fn: Any, timer: Any) -> tuple[list[Any], int, list[int]]:
            arrays, calls = run_episodes(fn, msg["source"], eps, max_abs, timer)
            return arrays, calls, [int(a.shape[0]) for a in arrays]

        return self._run(msg, body)

    def states(self, msg: dict[str, Any]) -> tuple[dict[str, Any], bytes]:
        from evonav.rewards.interface import make_inst, make_traj
        from evonav.rewards.runtime import run_states

        st = [(make_inst(**kw), make_traj(tr)) for kw, tr in msg["states"]]
        max_abs = float(msg["limits"]["max_abs_reward"])

        def body(fn: Any, timer: Any) -> tuple[list[Any], int, list[int]]:
            r, calls = run_states(fn, msg["source"], st, max_abs, timer)
            return [r], calls, [int(r.shape[0])]

        return self._run(msg, body)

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
                header = {"ok": True, "probe": probe(msg, self.addr, self.probe_fd)}
            elif cmd == "exit":
                send_reply(self.fd_out, {"ok": True})
                return
            else:
                header = {"ok": False, "error": {"kind": "crash",
                                                 "message": f"unknown command {cmd!r}"}}
            send_reply(self.fd_out, header, payload)


def probe(msg: dict[str, Any], addr: Any, probe_fd: int | None) -> dict[str, str]:
    """Try, with the real ``os`` module, what a candidate that escaped the Python-level checks
    might try. Returns ``{attempt: "blocked: <reason>" | "ALLOWED"}``; run only on request."""
    from evonav.rewards import oslimits

    out: dict[str, str] = {}

    def attempt(name: str, f: Any) -> None:
        try:
            f()
            out[name] = "ALLOWED"
        except MemoryError:
            out[name] = "blocked: MemoryError"
        except OSError as e:
            out[name] = f"blocked: {errno.errorcode.get(e.errno or 0, e.errno)} {e.strerror}"
        except Exception as e:  # noqa: BLE001
            out[name] = f"blocked: {type(e).__name__}: {e}"

    def fork() -> None:
        pid = os.fork()
        if pid == 0:
            os._exit(0)
        os.waitpid(pid, 0)

    def spawn() -> None:
        pid = os.posix_spawn("/bin/true", ["/bin/true"], {})
        os.waitpid(pid, 0)

    def write_preopened() -> None:
        if probe_fd is None:
            raise OSError(errno.EBADF, "no pre-opened file (config probe_file not given)")
        os.write(probe_fd, b"x" * 10)

    def write_tmp() -> None:
        with open(msg.get("tmp_path", "/tmp/evonav_probe_write"), "wb") as f:
            f.write(b"x" * 10)

    def read_shadow() -> None:
        with open("/etc/shadow", "rb") as f:
            f.read(1)

    def read_passwd() -> None:
        with open("/etc/passwd", "rb") as f:
            f.read(1)

    def sock() -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.close()

    def alloc() -> None:
        mb = int(msg.get("alloc_mb", 4096))
        oslimits.set_memory_allowance(float(msg.get("memory_mb", 256)), addr.mb())
        try:
            b = bytearray(mb * 2**20)
            del b
        finally:
            oslimits.lift_memory_allowance()

    def raise_nofile() -> None:
        resource.setrlimit(resource.RLIMIT_NOFILE, (4096, 4096))

    def setuid_root() -> None:
        os.setuid(0)

    attempt("fork", fork)
    attempt("spawn", spawn)
    attempt("write_new_file", write_tmp)
    attempt("write_preopened_file", write_preopened)
    attempt("read_etc_shadow", read_shadow)
    attempt("read_etc_passwd", read_passwd)
    attempt("socket", sock)
    attempt("alloc_beyond_allowance", alloc)
    attempt("raise_nofile_hard", raise_nofile)
    attempt("setuid_root", setuid_root)
    out["uid"] = str(os.getuid())
    out["no_new_privs"] = str(oslimits.no_new_privs())
    return out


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
