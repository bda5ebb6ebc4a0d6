"""OS confinement of a process that is about to run LLM-written reward code.

:func:`confine` is called by a process *on itself*, after it has imported and opened what it
needs and **before the candidate's module body runs**. It is used by every process that runs
candidate code: the per-candidate children of the Stage I / smoke-test workers
(:mod:`evonav.rewards._worker`) and the training workers of Stages II/III
(:mod:`evonav.rl.workers`). Layers, each applied when the kernel offers it (``require="auto"``)
or demanded (``require="strict"``: a missing one raises :class:`ConfinementUnavailable`):

``rlimits``    RLIMIT_AS / CPU / NOFILE / FSIZE / NPROC / CORE (see :mod:`oslimits`).
``netns``      ``unshare(CLONE_NEWNET)``: a network namespace with only a downed loopback (as
               root; otherwise tried inside a new user namespace).
``uid``        when started as root: switch to an unprivileged uid/gid of its own (one per worker
               slot, :func:`slot_uid`), no supplementary groups; root-only files become unreadable
               and processes of other slots unreachable.
``no_new_privs`` PR_SET_NO_NEW_PRIVS (and not dumpable): no privilege gain through exec.
``landlock``   the filesystem read-only (no execute) and only the system, Python and project
               folders readable (:func:`read_roots`; not home folders or /tmp), writes only
               beneath the process's own scratch/output folders, GPU device files read/write when asked; TCP bind/connect
               denied (ABI >= 4); signals and abstract unix sockets scoped to the sandbox
               (ABI >= 6).
``seccomp``    a BPF filter: execve/execveat, fork/vfork, clone without CLONE_THREAD, clone3
               (ENOSYS, so libc falls back to clone), ptrace and process_vm_*, the setuid family
               and capset, socket creation, namespaces/mounts, io_uring, bpf, perf, keyrings,
               TIOCSTI; kill/tgkill/rt_sigqueueinfo only to the process itself.

Each layer is reported in a :class:`ConfineReport` (``active`` / ``missing`` / ``notes``), which
the callers put into their results and ``run.json``.
"""

from __future__ import annotations

import ctypes
import glob
import os
import platform
import resource
import signal
import threading
from dataclasses import asdict, dataclass, field
from typing import Any, Iterable, Sequence

from evonav.rewards.oskernel import (DENIED_SYSCALLS, _libc, install_seccomp, landlock,
                                     seccomp_program)

#: Layers that :func:`confine` can apply, in the order it applies them.
LAYERS: tuple[str, ...] = ("rlimits", "netns", "uid", "no_new_privs", "landlock", "seccomp")

#: Default first uid of the sandbox range (candidates run as ``uid_base + slot`` when root).
#: 300000..300999 lies above the usual login range (1000..60000), ``nobody`` (65534) and the
#: usual subordinate-uid block of the first user (100000..165535).
DEFAULT_UID_BASE = 300_000
MAX_SLOTS = 1000

_PR_SET_NO_NEW_PRIVS = 38
_PR_GET_NO_NEW_PRIVS = 39
_PR_SET_DUMPABLE = 4
_PR_SET_SECCOMP = 22
_PR_GET_SECCOMP = 21
_CLONE_NEWNET = 0x40000000
_CLONE_NEWUSER = 0x10000000
_NR_LANDLOCK_CREATE_RULESET = 444


class ConfinementUnavailable(RuntimeError):
    """``require="strict"`` and a confinement layer is not available on this system."""


@dataclass
class ConfineReport:
    """What :func:`confine` applied: ``active`` layers, ``missing`` ones, details."""

    active: list[str] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    uid: int = -1
    landlock_abi: int = 0
    limits: dict[str, Any] = field(default_factory=dict)
    seconds: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


# --------------------------------------------------------------------------- uid slots
_slot_lock = threading.Lock()
_slots_used: set[int] = set()


def acquire_slot() -> int:
    """A worker-slot number unused by this process's other sandbox workers (0, 1, ...)."""
    with _slot_lock:
        for k in range(MAX_SLOTS):
            if k not in _slots_used:
                _slots_used.add(k)
                return k
    raise RuntimeError(f"more than {MAX_SLOTS} sandbox worker slots in use")


def release_slot(k: int) -> None:
    with _slot_lock:
        _slots_used.discard(k)


def slot_uid(slot: int, uid_base: int = DEFAULT_UID_BASE) -> int:
    """The uid (= gid) a candidate in worker slot ``slot`` runs as when started as root."""
    return int(uid_base) + int(slot)


# --------------------------------------------------------------------------- probes
def landlock_abi() -> int:
    """The kernel's Landlock ABI version (0: none)."""
    if platform.system() != "Linux" or platform.machine() not in ("x86_64", "AMD64"):
        return 0
    v = _libc.syscall(_NR_LANDLOCK_CREATE_RULESET, None, ctypes.c_size_t(0), ctypes.c_uint32(1))
    return int(v) if v > 0 else 0


def seccomp_available() -> bool:
    """Whether seccomp filters can be installed (Linux x86-64 with CONFIG_SECCOMP_FILTER)."""
    if platform.system() != "Linux" or platform.machine() not in ("x86_64", "AMD64"):
        return False
    return _libc.prctl(_PR_GET_SECCOMP, 0, 0, 0, 0) >= 0


def host_support(uid_base: int = DEFAULT_UID_BASE) -> dict[str, Any]:
    """Which layers this system offers to a process started like this one (no side effects)."""
    root = os.geteuid() == 0
    abi = landlock_abi()
    sup = {
        "rlimits": True,
        "netns": root or os.path.exists("/proc/self/ns/user"),
        "uid": root,
        "no_new_privs": platform.system() == "Linux",
        "landlock": abi > 0,
        "seccomp": seccomp_available(),
    }
    return {"available": [k for k in LAYERS if sup[k]],
            "unavailable": [k for k in LAYERS if not sup[k]],
            "root": root, "landlock_abi": abi, "uid_base": int(uid_base),
            "kernel": platform.release()}


def check_requirement(require: str, uid_base: int = DEFAULT_UID_BASE) -> dict[str, Any]:
    """Check ``require`` ("auto" | "strict") against :func:`host_support` in the host process.

    Returns the support dict plus ``require``. Raises :class:`ConfinementUnavailable` in strict
    mode when a layer is missing, and ``ValueError`` for an unknown ``require``.
    """
    if require not in ("auto", "strict"):
        raise ValueError(f"sandbox.require must be 'auto' or 'strict', got {require!r}")
    sup = host_support(uid_base)
    sup["require"] = require
    if require == "strict" and set(sup["unavailable"]) & set(required_layers(sup["root"])):
        raise ConfinementUnavailable(
            "sandbox.require is 'strict' but these confinement layers are not available here: "
            + ", ".join(sup["unavailable"]) + " (" + _why(sup) + "); see docs/security.md")
    return sup


def required_layers(root: bool) -> tuple[str, ...]:
    """What ``require="strict"`` demands: every layer for a root process; without root the
    per-slot uid cannot exist and the network namespace is optional (seccomp already denies
    creating sockets, Landlock denies TCP)."""
    return LAYERS if root else ("rlimits", "no_new_privs", "landlock", "seccomp")


def read_roots() -> list[str]:
    """Folders a confined process may read: the system's program and library folders,
    ``/etc``, ``/proc``, ``/sys``, ``/dev``, the Python installation and every ``sys.path``
    entry (the project and its virtual environment). Not: home folders, ``/root``, ``/tmp``
    or other projects."""
    import sys

    roots = ["/usr", "/lib", "/lib32", "/lib64", "/bin", "/sbin", "/etc", "/opt", "/proc",
             "/sys", "/dev"]
    roots += [sys.prefix, sys.base_prefix, sys.exec_prefix]
    pkg = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    roots.append(pkg)
    roots += [p for p in sys.path if p]
    out: list[str] = []
    for r in roots:
        r = os.path.realpath(r)
        if os.path.isdir(r) and r not in out:
            out.append(r)
    return out


def sandbox_record(limits: Any = None) -> dict[str, Any]:
    """For ``run.json`` of a stage whose trainings run candidates: ``require``, what this
    system offers (strict mode raises here, before any training); each training's record,
    measured by the host from ``/proc/<pid>`` (:mod:`evonav.rewards.procinfo`), is in its
    result (``extra["process_limits"]``)."""
    lim = dict(limits or {}) if not hasattr(limits, "require") else {
        "require": limits.require, "uid_base": limits.uid_base}
    sup = check_requirement(str(lim.get("require", "auto")),
                            int(lim.get("uid_base", DEFAULT_UID_BASE)))
    sup["per_training_report"] = ("extra.process_limits of each training result (measured by "
                                  "the host from /proc)")
    return sup


def _why(sup: dict[str, Any]) -> str:
    parts = []
    if "uid" in sup["unavailable"]:
        parts.append("not started as root, so no per-slot uid")
    if "landlock" in sup["unavailable"]:
        parts.append("kernel without Landlock")
    if "seccomp" in sup["unavailable"]:
        parts.append("no seccomp-bpf")
    if "netns" in sup["unavailable"]:
        parts.append("no network namespaces")
    return "; ".join(parts) or "see the notes"


# --------------------------------------------------------------------------- the layers
def _unshare_net(notes: list[str]) -> bool:
    flags = _CLONE_NEWNET if os.geteuid() == 0 else (_CLONE_NEWUSER | _CLONE_NEWNET)
    if _libc.unshare(ctypes.c_int(flags)) == 0:
        return True
    notes.append(f"unshare(CLONE_NEWNET) failed: {os.strerror(ctypes.get_errno())}")
    return False


def _chown_tree(path: str, uid: int) -> None:
    os.chown(path, uid, uid)
    for root, dirs, files in os.walk(path):
        for n in dirs + files:
            try:
                os.lchown(os.path.join(root, n), uid, uid)
            except OSError:
                pass


def _traversable(path: str, notes: list[str]) -> None:
    """Give the ancestors of ``path`` search permission for others (``o+x``: pass through,
    not list), so the sandbox uid can reach its own folder below a private one (e.g. 0700)."""
    import stat

    d = os.path.dirname(os.path.abspath(path))
    while True:
        st = os.stat(d)
        if not st.st_mode & stat.S_IXOTH:
            os.chmod(d, stat.S_IMODE(st.st_mode) | stat.S_IXOTH)
            notes.append(f"added o+x (traverse only) to {d}")
        parent = os.path.dirname(d)
        if parent == d:
            return
        d = parent


def _drop_uid(uid: int, write_dirs: Sequence[str], notes: list[str]) -> None:
    import sys

    for d in write_dirs:
        _chown_tree(d, uid)
        _traversable(d, notes)
    # the Python installation must stay importable (lazy imports), e.g. a pyenv under /root
    for d in {sys.base_prefix, sys.prefix, sys.exec_prefix}:
        _traversable(os.path.join(d, "x"), notes)
    os.setgroups([])
    os.setresgid(uid, uid, uid)
    os.setresuid(uid, uid, uid)
    if 0 in os.getresuid() or 0 in os.getresgid():  # pragma: no cover - kernel refused
        raise OSError("could not drop root privileges")


def gpu_device_files() -> list[str]:
    """The NVIDIA device files a CUDA training process needs (``/dev/nvidia*``)."""
    return sorted(glob.glob("/dev/nvidia*")) + sorted(glob.glob("/dev/nvidia-caps/*"))


_CONFINED = False


def is_confined() -> bool:
    """Whether :func:`confine` has run in this process."""
    return _CONFINED


# --------------------------------------------------------------------------- entry point
def confine(*, require: str = "auto", uid: int | None = None, write_dirs: Iterable[str] = (),
            device_files: Iterable[str] = (), memory_mb: float | None = None,
            memory_cap_mb: float | None = None, cpu_s: float | None = None,
            fsize_mb: float = 0.0, spare_fds: int = 0, allow_threads: bool = False,
            keep_fds: Iterable[int] | None = None, max_tasks: int | None = None
            ) -> ConfineReport:
    """Confine the calling process, irreversibly (see the module docstring for the layers).

    Call it in the process that will run candidate code, single-threaded, after imports and
    before the candidate's source is executed.

    Args:
        require: "auto" (apply what the system offers, report the rest) or "strict" (raise
            :class:`ConfinementUnavailable` when any layer cannot be applied).
        uid: when running as root, the uid/gid to switch to (None: keep root; the ``uid``
            layer is then missing). Ignored for non-root processes.
        write_dirs: folders the process may write beneath (created if absent; chowned to
            ``uid`` before the switch).
        device_files: device files opened read/write later (GPU: :func:`gpu_device_files`).
        memory_mb: address-space allowance above the current size (None: only the cap).
        memory_cap_mb: hard RLIMIT_AS (None: unlimited; CUDA processes need that).
        cpu_s: CPU seconds from now (None: no CPU limit).
        fsize_mb: largest file the process may write (0: none).
        spare_fds: descriptors that may still be opened (0: none, and every free slot below
            the limit is filled with /dev/null).
        allow_threads: keep RLIMIT_NPROC open (torch and CUDA start threads; forks are still
            denied by seccomp).
        keep_fds: when given, every other descriptor above 2 is closed first.
        max_tasks: with ``allow_threads``, RLIMIT_NPROC (soft and hard) for the slot's uid: a
            cap on the process's threads (binds only with the per-slot uid).

    Returns:
        The :class:`ConfineReport`.

    Raises:
        ConfinementUnavailable: strict mode and a layer failed.
    """
    from evonav.rewards import oslimits

    if require not in ("auto", "strict"):
        raise ValueError(f"require must be 'auto' or 'strict', got {require!r}")
    import time

    t_start = time.perf_counter()
    rep = ConfineReport()
    notes = rep.notes
    write_dirs = [os.path.abspath(d) for d in write_dirs]
    for d in write_dirs:
        os.makedirs(d, exist_ok=True)
    device_files = list(device_files)
    if keep_fds is not None:
        keep = set(keep_fds) | {0, 1, 2}
        for fd in oslimits.open_fds():
            if fd not in keep:
                try:
                    os.close(fd)
                except OSError:
                    pass
    root = os.geteuid() == 0
    ok: dict[str, bool] = {}

    # rlimits that need the current state, before anything else
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    if memory_cap_mb is not None:
        cap = int(memory_cap_mb * 2**20)
        resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
    if memory_mb is not None:  # soft and hard: the candidate cannot raise them again
        rep.limits["as_soft_mb"] = oslimits.set_memory_allowance(
            memory_mb, oslimits.current_address_space_mb(), hard=True)
    if cpu_s is not None:
        rep.limits["cpu_soft_s"] = oslimits.set_cpu_allowance(cpu_s, hard=True)

    ok["netns"] = _unshare_net(notes)
    if root and uid is not None:
        try:
            _drop_uid(int(uid), write_dirs, notes)
            ok["uid"] = True
        except OSError as e:
            notes.append(f"could not switch to uid {uid}: {e}")
            ok["uid"] = False
    else:
        ok["uid"] = False
        if root:
            notes.append("running as root without a sandbox uid")
    ok["no_new_privs"] = _libc.prctl(_PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0) == 0
    _libc.prctl(_PR_SET_DUMPABLE, 0, 0, 0, 0)
    abi = landlock_abi()
    rep.landlock_abi = abi
    ok["landlock"] = abi > 0 and landlock(abi, read_roots(), write_dirs, device_files, notes)
    if abi == 0:
        notes.append("kernel has no Landlock: the filesystem is not read-only")

    # descriptor, file-size and process limits
    fsize = int(max(fsize_mb, 0.0) * 2**20)
    resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, fsize))
    nofile = max(oslimits.open_fds() + [2]) + 1 + int(spare_fds)
    resource.setrlimit(resource.RLIMIT_NOFILE, (nofile, nofile))
    if spare_fds == 0:
        oslimits._fill_fd_table(nofile)
    rep.limits.update(fsize=fsize, nofile=nofile)
    if not allow_threads:
        resource.setrlimit(resource.RLIMIT_NPROC, (0, 0))
        rep.limits["nproc"] = 0
    elif max_tasks is not None and ok["uid"]:  # counts the slot uid's threads (its own)
        resource.setrlimit(resource.RLIMIT_NPROC, (int(max_tasks), int(max_tasks)))
        rep.limits["nproc"] = int(max_tasks)
    if (not allow_threads or max_tasks is not None) and not ok["uid"]:
        notes.append("RLIMIT_NPROC does not bind for root" if root else
                     "RLIMIT_NPROC counts every process of the shared uid")
    ok["rlimits"] = True
    ok["seccomp"] = seccomp_available() and install_seccomp(notes)
    if not ok["seccomp"] and not seccomp_available():
        notes.append("no seccomp-bpf on this system")
    rep.active = [k for k in LAYERS if ok.get(k)]
    rep.missing = [k for k in LAYERS if not ok.get(k)]
    rep.uid = os.getuid()
    rep.seconds = time.perf_counter() - t_start
    global _CONFINED
    _CONFINED = True
    signal.signal(signal.SIGVTALRM, signal.SIG_DFL)  # the hard per-call CPU limit terminates
    lacking = [k for k in required_layers(root) if k in rep.missing]
    if require == "strict" and lacking:
        raise ConfinementUnavailable("confinement layers missing: " + ", ".join(lacking)
                                     + "; " + "; ".join(notes))
    return rep


__all__ = [
    "LAYERS", "DEFAULT_UID_BASE", "ConfineReport", "ConfinementUnavailable", "confine",
    "host_support", "check_requirement", "sandbox_record", "required_layers", "read_roots", "landlock_abi", "seccomp_available", "slot_uid",
    "acquire_slot", "release_slot", "is_confined", "gpu_device_files", "seccomp_program", "DENIED_SYSCALLS",
]
