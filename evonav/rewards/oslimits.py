"""OS-level confinement of a process that runs reward candidates.

:func:`apply_process_limits` is called by a process *on itself*, after it has imported and
opened everything it needs. The sandbox workers call it at start; an RL training worker that
runs a :class:`~evonav.rewards.sandbox.GuardedReward` inside its env should call it too.

What it does, and what holds when the process runs as root (as here and in CI):

* ``RLIMIT_CORE = 0``: no core files.
* ``RLIMIT_FSIZE = 0``: writing to any regular file fails (``EFBIG``/SIGXFSZ, which is set to be
  ignored so the write returns an error). Pipes and sockets are not files, so the process can
  still talk to its parent. Holds for root.
* ``RLIMIT_NOFILE = highest open fd + 1 (+ spare)``, and (without spare) every hole below it
  filled with a read-only ``/dev/null``: no new file, socket or pipe can be opened.
  Holds for root (an unprivileged process cannot raise the hard limit; root could, so we drop
  root first, see below).
* ``PR_SET_NO_NEW_PRIVS``: exec of a setuid binary cannot regain privileges.
* **Dropping root**: when the euid is 0 and ``drop_privileges`` is true, the process switches to
  ``nobody`` (uid/gid 65534, no supplementary groups). Only then does ``RLIMIT_NPROC`` bind:
  the kernel exempts uid 0 (and CAP_SYS_RESOURCE / CAP_SYS_ADMIN) from it. As ``nobody`` the
  process also cannot read root-only files (``/etc/shadow``) or write root-owned directories,
  and cannot raise any hard limit again.
* ``RLIMIT_NPROC = 0``: no fork, no new threads (threads count too: start thread pools such as
  torch's or OpenBLAS's *before* calling this, or set them to one thread).
* ``RLIMIT_AS`` soft limit = current address space + ``memory_mb`` (hard limit
  ``memory_cap_mb``): a bigger allocation raises ``MemoryError``.
* ``RLIMIT_CPU`` soft limit = CPU time used so far + ``cpu_s``: beyond it the kernel sends
  SIGXCPU (the sandbox worker turns it into a ``timeout`` failure; elsewhere it kills).

The sandbox tests verify each of these as root with a fixed probe that runs *real* ``os`` calls
inside a confined worker (the smuggled-path case of a candidate that escaped the Python-level
checks): ``tests/test_rewards_sandbox.py::test_os_limits_hold``.
"""

from __future__ import annotations

import ctypes
import os
import resource
import signal
from dataclasses import dataclass, field
from typing import Any

NOBODY_UID = 65534
NOBODY_GID = 65534
_PR_SET_NO_NEW_PRIVS = 38
_PR_GET_NO_NEW_PRIVS = 39
_PAGE = os.sysconf("SC_PAGE_SIZE")


@dataclass
class LimitReport:
    """What :func:`apply_process_limits` applied (for logs and tests)."""

    uid: int
    gid: int
    dropped_root: bool
    no_new_privs: bool
    nofile: int
    fsize: int
    nproc: int | None
    as_soft_mb: float | None
    cpu_soft_s: float | None
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def _libc() -> Any:
    return ctypes.CDLL(None, use_errno=True)


def no_new_privs() -> bool:
    """Whether PR_SET_NO_NEW_PRIVS is set for this process."""
    return bool(_libc().prctl(_PR_GET_NO_NEW_PRIVS, 0, 0, 0, 0))


def open_fds() -> list[int]:
    """File descriptors currently open in this process."""
    try:
        return sorted(int(x) for x in os.listdir("/proc/self/fd"))
    except OSError:
        return [fd for fd in range(256) if _fd_open(fd)]


def _fd_open(fd: int) -> bool:
    try:
        os.fstat(fd)
        return True
    except OSError:
        return False


class AddressSpace:
    """Reads this process's address-space size from an fd opened once (works after NOFILE)."""

    def __init__(self) -> None:
        self.fd = os.open("/proc/self/statm", os.O_RDONLY)

    def mb(self) -> float:
        raw = os.pread(self.fd, 256, 0).split()
        return int(raw[0]) * _PAGE / 2**20


def cpu_used_s() -> float:
    """User + system CPU seconds used by this process."""
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def set_memory_allowance(memory_mb: float, current_mb: float, hard: bool = False) -> float:
    """Set RLIMIT_AS to ``current_mb + memory_mb`` (capped at the hard limit): the soft limit,
    and with ``hard`` the hard limit too, so the process cannot raise it again (a process that
    runs a candidate sets both; it never needs more).

    Returns the limit in MiB.
    """
    soft, cap = resource.getrlimit(resource.RLIMIT_AS)
    want = int((current_mb + memory_mb) * 2**20)
    if cap != resource.RLIM_INFINITY:
        want = min(want, cap)
    resource.setrlimit(resource.RLIMIT_AS, (want, want if hard else cap))
    return want / 2**20


def lift_memory_allowance() -> None:
    """Raise the RLIMIT_AS soft limit back to the hard limit (e.g. to receive a dataset)."""
    _, hard = resource.getrlimit(resource.RLIMIT_AS)
    resource.setrlimit(resource.RLIMIT_AS, (hard, hard))


#: Seconds of CPU between RLIMIT_CPU's soft limit (SIGXCPU, a typed ``timeout``) and its hard
#: limit (SIGKILL, for a process that ignores SIGXCPU) when both are set.
CPU_HARD_MARGIN_S = 1


def set_cpu_allowance(cpu_s: float | None, hard: bool = False) -> float | None:
    """Set RLIMIT_CPU soft = used + ``cpu_s`` (None lifts it to the hard limit); with ``hard``
    the hard limit becomes soft + :data:`CPU_HARD_MARGIN_S`, which the process cannot raise."""
    _, cap = resource.getrlimit(resource.RLIMIT_CPU)
    if cpu_s is None:
        resource.setrlimit(resource.RLIMIT_CPU, (cap, cap))
        return None
    want = int(cpu_used_s() + cpu_s) + 1
    if cap != resource.RLIM_INFINITY:
        want = min(want, cap)
    top = want + CPU_HARD_MARGIN_S if hard else cap
    if cap != resource.RLIM_INFINITY:
        top = min(top, cap)
    resource.setrlimit(resource.RLIMIT_CPU, (want, top))
    return float(want)


def drop_root() -> bool:
    """Switch a root process to ``nobody``; returns whether it did. No-op for non-root."""
    if os.geteuid() != 0:
        return False
    os.setgroups([])
    os.setgid(NOBODY_GID)
    os.setuid(NOBODY_UID)
    if os.geteuid() == 0 or os.getuid() == 0:  # pragma: no cover - kernel refused
        raise OSError("could not drop root privileges")
    return True


def apply_process_limits(memory_mb: float | None = 1024.0, cpu_s: float | None = None, *,
                         memory_cap_mb: float | None = 16384.0, drop_privileges: bool = True,
                         spare_fds: int = 0, allow_threads: bool = False,
                         fsize_mb: float = 0.0) -> LimitReport:
    """Confine the calling process (irreversibly). See the module docstring for each limit.

    Args:
        memory_mb: address-space allowance above the current size (None: no soft limit).
        cpu_s: CPU-second allowance from now (None: no soft limit).
        memory_cap_mb: hard RLIMIT_AS in MiB (None: unlimited).
        drop_privileges: when running as root, switch to ``nobody`` (needed for NPROC to bind).
        spare_fds: how many additional file descriptors may still be opened.
        allow_threads: leave RLIMIT_NPROC alone (for processes that must start threads later;
            then fork is *not* blocked at the OS level).
        fsize_mb: largest file the process may write, MiB (0: no file writes at all; a
            training process that must save checkpoints uses a cap instead).

    Returns:
        A :class:`LimitReport`.

    Raises:
        OSError: if a limit cannot be set.
    """
    notes: list[str] = []
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes fail with EFBIG instead of killing
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    if memory_cap_mb is not None:
        cap = int(memory_cap_mb * 2**20)
        resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
    as_soft = None
    if memory_mb is not None:
        as_soft = set_memory_allowance(memory_mb, current_address_space_mb())
    cpu_soft = set_cpu_allowance(cpu_s) if cpu_s is not None else None
    if _libc().prctl(_PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0) != 0:  # pragma: no cover
        raise OSError(ctypes.get_errno(), "prctl(PR_SET_NO_NEW_PRIVS) failed")
    dropped = False
    if drop_privileges:
        try:
            dropped = drop_root()
        except PermissionError as e:  # e.g. a container without CAP_SETUID
            notes.append(f"could not drop root privileges: {e}")
    if os.geteuid() == 0:
        notes.append("running as root: RLIMIT_NPROC does not bind, fork is not blocked")
    nproc = None
    if not allow_threads:
        resource.setrlimit(resource.RLIMIT_NPROC, (0, 0))
        nproc = 0
    fsize = int(max(fsize_mb, 0.0) * 2**20)
    resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, fsize))
    nofile = max(open_fds() + [2]) + 1 + int(spare_fds)
    resource.setrlimit(resource.RLIMIT_NOFILE, (nofile, nofile))
    if spare_fds == 0:
        _fill_fd_table(nofile)
    return LimitReport(uid=os.getuid(), gid=os.getgid(), dropped_root=dropped,
                       no_new_privs=no_new_privs(), nofile=nofile, fsize=fsize, nproc=nproc,
                       as_soft_mb=as_soft, cpu_soft_s=cpu_soft, notes=notes)


def _fill_fd_table(limit: int) -> int:
    """Occupy every free descriptor below the limit with /dev/null (read-only), so that no
    later ``open``/``socket`` can succeed in a hole left by files closed earlier."""
    n = 0
    for _ in range(limit):
        try:
            os.open("/dev/null", os.O_RDONLY)
            n += 1
        except OSError:
            break
    return n


def current_address_space_mb() -> float:  # noqa: N802 - small helper
    """Current address-space size in MiB (opens and closes /proc/self/statm)."""
    with open("/proc/self/statm", "rb") as f:
        return int(f.read().split()[0]) * _PAGE / 2**20
