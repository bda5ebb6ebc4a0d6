"""The parent's side of one sandbox worker process (:mod:`evonav.rewards._worker` is the
child's side): :class:`WorkerProc` starts a fresh ``python -I`` fork server in its own session
with a minimal environment and its worker slot (uid), speaks the length-prefixed channel to it
(requests as pickle *to* the worker; replies as a JSON header + raw float64 payload, size- and
depth-checked, never unpickled), keeps the tail of its stderr, and says why it died.

Used by :class:`evonav.rewards.pool.SandboxPool`; a reply past its deadline raises
:class:`WorkerDeadline`, a dead or malformed worker :class:`WorkerDead`.
"""

from __future__ import annotations

import collections
import json
import os
import pickle
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, Mapping

from evonav.rewards._worker import _LEN, write_all
from evonav.rewards.confine import acquire_slot, release_slot, slot_uid
from evonav.rewards.sandbox_limits import SandboxLimits

_PKG_ROOT = str(Path(__file__).resolve().parents[2])
_BOOT = ("import sys; sys.path.insert(0, {root!r}); "
         "from evonav.rewards._worker import main; main()")
_MAX_HEADER = 1 << 20


class WorkerDeadline(Exception):
    """The worker's reply did not come before the deadline."""


class WorkerDead(Exception):
    """The worker closed its channel, or sent a malformed / oversized reply."""


def signal_name(sig: int) -> str:
    try:
        return signal.Signals(sig).name
    except ValueError:
        return f"signal {sig}"


class WorkerProc:
    """One worker process and its channel (parent side)."""

    def __init__(self, limits: SandboxLimits, extra_cfg: Mapping[str, Any] | None = None) -> None:
        self.limits = limits
        self.slot = acquire_slot()
        self.dir = tempfile.mkdtemp(prefix="evonav-sbx-")
        os.chmod(self.dir, 0o755)
        env = {
            "PATH": os.environ.get("PATH", "/usr/bin:/bin"), "LANG": "C.UTF-8",
            "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
            "NUMEXPR_NUM_THREADS": "1", "PYTHONDONTWRITEBYTECODE": "1", "PYTHONHASHSEED": "0",
        }
        self.proc = subprocess.Popen(
            [sys.executable, "-I", "-c", _BOOT.format(root=_PKG_ROOT)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            cwd=self.dir, env=env, start_new_session=True, close_fds=True)
        assert self.proc.stdin and self.proc.stdout and self.proc.stderr
        self.fd_in = self.proc.stdout.fileno()
        self.fd_out = self.proc.stdin.fileno()
        self.stderr_tail: collections.deque[bytes] = collections.deque(maxlen=64)
        self._drain = threading.Thread(target=self._drain_stderr, daemon=True)
        self._drain.start()
        self.loaded: set[str] = set()
        self.killed = False
        self.ready = False
        self.limit_report: dict[str, Any] | None = None
        self.support: dict[str, Any] | None = None
        self.scratch: dict[str, Any] | None = None
        uid = slot_uid(self.slot, limits.uid_base) if limits.drop_privileges else None
        cfg = {"cmd": "config", "memory_cap_mb": limits.memory_cap_mb, "uid": uid,
               "uid_base": limits.uid_base, "require": limits.require,
               "scratch": os.path.join(self.dir, "scratch"),
               "test_skip_ast_check": bool(limits.test_skip_ast_check),
               "scratch_mb": limits.scratch_mb, "scratch_inodes": limits.scratch_inodes,
               "recursion_limit": limits.recursion_limit}
        cfg.update(extra_cfg or {})
        self._cfg = cfg
        try:
            self.send(cfg)
        except OSError:
            pass  # died at start; noticed at first use

    def _drain_stderr(self) -> None:
        f = self.proc.stderr
        try:
            while True:
                b = f.read1(4096) if hasattr(f, "read1") else f.read(4096)  # type: ignore[union-attr]
                if not b:
                    return
                self.stderr_tail.append(b)
        except (OSError, ValueError):
            return

    @property
    def pid(self) -> int:
        return self.proc.pid

    def send(self, msg: Mapping[str, Any]) -> None:
        data = pickle.dumps(dict(msg), protocol=5)
        write_all(self.fd_out, _LEN.pack(len(data)) + data)

    def _read(self, n: int, deadline: float | None) -> bytes:
        buf = bytearray()
        while len(buf) < n:
            timeout = None if deadline is None else deadline - time.monotonic()
            if timeout is not None and timeout <= 0:
                raise WorkerDeadline()
            r, _, _ = select.select([self.fd_in], [], [], timeout)
            if not r:
                raise WorkerDeadline()
            b = os.read(self.fd_in, min(n - len(buf), 1 << 20))
            if not b:
                raise WorkerDead()
            buf += b
        return bytes(buf)

    def recv(self, deadline: float | None, max_payload: int) -> tuple[dict[str, Any], bytes]:
        hn = _LEN.unpack(self._read(8, deadline))[0]
        if hn > _MAX_HEADER:
            raise WorkerDead("oversized reply header")
        try:
            header = json.loads(self._read(hn, deadline))
        except (ValueError, RecursionError):
            raise WorkerDead("malformed reply header") from None
        if not isinstance(header, dict):
            raise WorkerDead("malformed reply header")
        pn = _LEN.unpack(self._read(8, deadline))[0]
        if pn > max_payload:
            raise WorkerDead("oversized reply payload")
        return header, self._read(pn, deadline)

    def ensure_ready(self) -> None:
        if self.ready:
            return
        header, _ = self.recv(time.monotonic() + self.limits.startup_timeout_s, 0)
        if not header.get("ok"):
            raise WorkerDead(f"worker setup failed: {str(header)[:500]}")
        self.support = header.get("support")
        self.scratch = header.get("scratch")
        self.ready = True

    def death_reason(self) -> str:
        try:
            rc = self.proc.wait(timeout=2.0)
        except subprocess.TimeoutExpired:
            self.kill()
            rc = self.proc.returncode
        if rc is None:
            return "worker stopped answering"
        if rc < 0:
            name = signal_name(-rc)
            hint = " (possibly the out-of-memory killer)" if -rc == signal.SIGKILL else ""
            return f"worker process died with {name}{hint}"
        return f"worker process exited with status {rc}"

    def stderr_text(self, limit: int = 2000) -> str:
        return b"".join(self.stderr_tail).decode("utf-8", "replace")[-limit:]

    def kill(self) -> None:
        self.killed = True
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        try:
            self.proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:  # pragma: no cover
            pass
        self._cleanup()

    def close(self) -> None:
        """Stop the worker. It holds nothing worth a graceful exit, so its group is killed."""
        if self.proc.poll() is None:
            self.kill()
        self._cleanup()

    def _cleanup(self) -> None:
        for f in (self.proc.stdin, self.proc.stdout):
            try:
                if f:
                    f.close()
            except OSError:
                pass
        shutil.rmtree(self.dir, ignore_errors=True)
        if self.slot is not None:
            release_slot(self.slot)
            self.slot = None


__all__ = ["WorkerProc", "WorkerDeadline", "WorkerDead", "signal_name"]
