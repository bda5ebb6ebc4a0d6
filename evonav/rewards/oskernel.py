"""Linux primitives of the confinement, via ctypes (x86-64): Landlock rulesets and a seccomp-bpf
filter. Used by :func:`evonav.rewards.confine.confine`; see there and ``docs/security.md`` for
what each one stops.

Landlock: ``include/uapi/linux/landlock.h`` (ABI 1-7 handled); seccomp: ``linux/seccomp.h`` and
``linux/filter.h``. No dependency beyond libc.
"""

from __future__ import annotations

import ctypes
import errno
import os
import struct
from typing import Sequence

_libc = ctypes.CDLL(None, use_errno=True)
_libc.syscall.restype = ctypes.c_long
_CLONE_THREAD = 0x00010000


# Landlock (include/uapi/linux/landlock.h); x86-64 syscall numbers
_NR_LANDLOCK_CREATE_RULESET = 444
_NR_LANDLOCK_ADD_RULE = 445
_NR_LANDLOCK_RESTRICT_SELF = 446
_LL_RULE_PATH_BENEATH = 1
_FS_EXECUTE, _FS_WRITE_FILE, _FS_READ_FILE, _FS_READ_DIR = 1 << 0, 1 << 1, 1 << 2, 1 << 3
_FS_TRUNCATE, _FS_IOCTL_DEV = 1 << 14, 1 << 15
_NET_BIND_TCP, _NET_CONNECT_TCP = 1 << 0, 1 << 1
_SCOPE_ABSTRACT_UNIX, _SCOPE_SIGNAL = 1 << 0, 1 << 1


class _RulesetAttr(ctypes.Structure):
    _fields_ = [("handled_access_fs", ctypes.c_uint64), ("handled_access_net", ctypes.c_uint64),
                ("scoped", ctypes.c_uint64)]


class _PathBeneath(ctypes.Structure):
    _pack_ = 1
    _fields_ = [("allowed_access", ctypes.c_uint64), ("parent_fd", ctypes.c_int32)]


def _fs_mask(abi: int) -> int:
    m = (1 << 13) - 1                      # ABI 1: execute .. make_sym
    if abi >= 2:
        m |= 1 << 13                       # refer
    if abi >= 3:
        m |= _FS_TRUNCATE
    if abi >= 5:
        m |= _FS_IOCTL_DEV
    return m


def landlock(abi: int, read_roots: Sequence[str], write_dirs: Sequence[str],
             device_files: Sequence[str], notes: list[str]) -> bool:
    """Restrict this thread (and later children) with a Landlock ruleset; False on failure."""
    fs = _fs_mask(abi)
    attr = _RulesetAttr(handled_access_fs=fs,
                        handled_access_net=(_NET_BIND_TCP | _NET_CONNECT_TCP) if abi >= 4 else 0,
                        scoped=(_SCOPE_ABSTRACT_UNIX | _SCOPE_SIGNAL) if abi >= 6 else 0)
    size = 8 if abi < 4 else 16 if abi < 6 else 24
    rfd = _libc.syscall(_NR_LANDLOCK_CREATE_RULESET, ctypes.byref(attr), ctypes.c_size_t(size),
                        ctypes.c_uint32(0))
    if rfd < 0:
        notes.append(f"landlock_create_ruleset failed: {os.strerror(ctypes.get_errno())}")
        return False
    rfd = int(rfd)
    file_rights = _FS_READ_FILE | _FS_WRITE_FILE | (_FS_TRUNCATE if abi >= 3 else 0)
    rules = [(r, _FS_READ_FILE | _FS_READ_DIR) for r in read_roots]
    rules += [(d, fs & ~_FS_EXECUTE) for d in write_dirs]
    rules += [(f, file_rights | (_FS_IOCTL_DEV if abi >= 5 else 0)) for f in device_files]
    rules += [("/dev/null", file_rights)]
    try:
        for path, access in rules:
            try:
                pfd = os.open(path, os.O_PATH | os.O_CLOEXEC)
            except OSError as e:
                notes.append(f"landlock: cannot open {path}: {e.strerror}")
                continue
            try:
                if not os.path.isdir(path):
                    access &= _FS_READ_FILE | _FS_WRITE_FILE | _FS_TRUNCATE | _FS_IOCTL_DEV
                rule = _PathBeneath(allowed_access=access & fs, parent_fd=pfd)
                if _libc.syscall(_NR_LANDLOCK_ADD_RULE, ctypes.c_int(rfd),
                                 ctypes.c_int(_LL_RULE_PATH_BENEATH), ctypes.byref(rule),
                                 ctypes.c_uint32(0)) != 0:
                    notes.append(f"landlock_add_rule({path}) failed: "
                                 f"{os.strerror(ctypes.get_errno())}")
            finally:
                os.close(pfd)
        if _libc.syscall(_NR_LANDLOCK_RESTRICT_SELF, ctypes.c_int(rfd), ctypes.c_uint32(0)) != 0:
            notes.append(f"landlock_restrict_self failed: {os.strerror(ctypes.get_errno())}")
            return False
    finally:
        os.close(rfd)
    if abi < 4:
        notes.append(f"Landlock ABI {abi}: no TCP bind/connect filtering")
    if abi < 6:
        notes.append(f"Landlock ABI {abi}: no signal / abstract-unix-socket scoping")
    return True


# seccomp-bpf (linux/filter.h, linux/seccomp.h); x86-64 syscall numbers
_BPF_LD_W_ABS = 0x20
_BPF_JEQ_K = 0x15
_BPF_JGE_K = 0x35
_BPF_JSET_K = 0x45
_BPF_RET_K = 0x06
_RET_ALLOW = 0x7FFF0000
_RET_KILL_PROCESS = 0x80000000
_RET_ERRNO = 0x00050000
_AUDIT_ARCH_X86_64 = 0xC000003E
_SECCOMP_SET_MODE_FILTER = 1
_SECCOMP_FILTER_FLAG_TSYNC = 1
_NR_SECCOMP = 317

#: Syscalls denied outright (EPERM), x86-64 numbers.
DENIED_SYSCALLS: dict[str, int] = {
    "socket": 41, "fork": 57, "vfork": 58, "execve": 59, "ptrace": 101, "setuid": 105,
    "setgid": 106, "setreuid": 113, "setregid": 114, "setgroups": 116, "setresuid": 117,
    "setresgid": 119, "setfsuid": 122, "setfsgid": 123, "capset": 126, "personality": 135,
    "pivot_root": 155, "chroot": 161, "acct": 163, "mount": 165, "umount2": 166, "swapon": 167,
    "swapoff": 168, "reboot": 169, "sethostname": 170, "setdomainname": 171,
    "init_module": 175, "delete_module": 176, "quotactl": 179, "tkill": 200,
    "kexec_load": 246, "add_key": 248, "request_key": 249, "keyctl": 250, "unshare": 272,
    "perf_event_open": 298, "name_to_handle_at": 303, "open_by_handle_at": 304, "setns": 308,
    "process_vm_readv": 310, "process_vm_writev": 311, "kcmp": 312, "finit_module": 313,
    "kexec_file_load": 320, "bpf": 321, "execveat": 322, "userfaultfd": 323,
    "pidfd_send_signal": 424, "io_uring_setup": 425, "io_uring_enter": 426,
    "io_uring_register": 427, "open_tree": 428, "move_mount": 429, "fsopen": 430,
    "fsconfig": 431, "fsmount": 432, "fspick": 433, "pidfd_open": 434, "pidfd_getfd": 438,
    "mount_setattr": 442,
}
_NR_CLONE, _NR_CLONE3, _NR_KILL, _NR_TGKILL, _NR_IOCTL = 56, 435, 62, 234, 16
_NR_RT_SIGQUEUEINFO, _NR_RT_TGSIGQUEUEINFO = 129, 297
_TIOCSTI, _TIOCLINUX = 0x5412, 0x541C
_ARG0_LO, _ARG0_HI, _ARG1_LO = 16, 20, 24


def _ins(code: int, k: int, jt: int = 0, jf: int = 0) -> bytes:
    return struct.pack("HBBI", code, jt, jf, k & 0xFFFFFFFF)


def seccomp_program(pid: int) -> bytes:
    """The BPF program (bytes of ``struct sock_filter``) for a process with id ``pid``."""
    eperm = _RET_ERRNO | errno.EPERM
    p = [_ins(_BPF_LD_W_ABS, 4), _ins(_BPF_JEQ_K, _AUDIT_ARCH_X86_64, 1, 0),
         _ins(_BPF_RET_K, _RET_KILL_PROCESS), _ins(_BPF_LD_W_ABS, 0),
         _ins(_BPF_JGE_K, 0x40000000, 0, 1), _ins(_BPF_RET_K, eperm)]   # no x32 ABI
    for nr in sorted(DENIED_SYSCALLS.values()):
        p += [_ins(_BPF_JEQ_K, nr, 0, 1), _ins(_BPF_RET_K, eperm)]
    p += [_ins(_BPF_JEQ_K, _NR_CLONE3, 0, 1), _ins(_BPF_RET_K, _RET_ERRNO | errno.ENOSYS)]
    # clone: only threads
    p += [_ins(_BPF_JEQ_K, _NR_CLONE, 0, 4), _ins(_BPF_LD_W_ABS, _ARG0_LO),
          _ins(_BPF_JSET_K, _CLONE_THREAD, 1, 0), _ins(_BPF_RET_K, eperm),
          _ins(_BPF_RET_K, _RET_ALLOW)]
    # signals: only to this process
    for nr in (_NR_KILL, _NR_TGKILL, _NR_RT_SIGQUEUEINFO, _NR_RT_TGSIGQUEUEINFO):
        p += [_ins(_BPF_JEQ_K, nr, 0, 6), _ins(_BPF_LD_W_ABS, _ARG0_HI),
              _ins(_BPF_JEQ_K, 0, 0, 2), _ins(_BPF_LD_W_ABS, _ARG0_LO),
              _ins(_BPF_JEQ_K, pid, 1, 0), _ins(_BPF_RET_K, eperm), _ins(_BPF_RET_K, _RET_ALLOW)]
    # ioctl: no terminal input injection
    p += [_ins(_BPF_JEQ_K, _NR_IOCTL, 0, 5), _ins(_BPF_LD_W_ABS, _ARG1_LO),
          _ins(_BPF_JEQ_K, _TIOCSTI, 2, 0), _ins(_BPF_JEQ_K, _TIOCLINUX, 1, 0),
          _ins(_BPF_RET_K, _RET_ALLOW), _ins(_BPF_RET_K, eperm)]
    p.append(_ins(_BPF_RET_K, _RET_ALLOW))
    return b"".join(p)


class _SockFprog(ctypes.Structure):
    _fields_ = [("len", ctypes.c_ushort), ("filter", ctypes.c_void_p)]


def install_seccomp(notes: list[str]) -> bool:
    """Install :func:`seccomp_program` for all threads (TSYNC); False on failure."""
    prog = seccomp_program(os.getpid())
    buf = ctypes.create_string_buffer(prog, len(prog))
    fprog = _SockFprog(len=len(prog) // 8, filter=ctypes.cast(buf, ctypes.c_void_p))
    r = _libc.syscall(_NR_SECCOMP, ctypes.c_uint(_SECCOMP_SET_MODE_FILTER),
                      ctypes.c_uint(_SECCOMP_FILTER_FLAG_TSYNC), ctypes.byref(fprog))
    if r != 0:
        notes.append(f"seccomp filter not installed: {os.strerror(ctypes.get_errno())}")
        return False
    return True



# private scratch filesystem (include/uapi/linux/mount.h, sched.h)
_CLONE_NEWNS = 0x00020000
_MS_NOSUID, _MS_NODEV, _MS_NOEXEC, _MS_REC, _MS_PRIVATE = 2, 4, 8, 1 << 14, 1 << 18


def private_scratch(target: str, size_mb: float, inodes: int) -> dict:
    """Give the calling (single-threaded, root) process a private mount namespace and mount a
    fresh tmpfs at ``target`` with ``size`` and ``nr_inodes`` caps (nosuid, nodev, noexec):
    the scratch of the candidates it runs is then its own filesystem, which bounds their bytes
    *and* inodes (files, folders, links), and vanishes with the namespace. Its children inherit
    it. Returns ``{"kind": "tmpfs", ...}`` or ``{"kind": "disk", "why": ...}`` when that is not
    possible here (not root, no mount namespaces)."""
    size = max(1, int(size_mb * 2**20))
    desc = {"kind": "tmpfs", "size_bytes": size, "inodes": int(inodes),
            "namespace": "private mount namespace"}
    if os.geteuid() != 0:
        return {"kind": "disk", "why": "not root: no private mount namespace"}
    if _libc.unshare(ctypes.c_int(_CLONE_NEWNS)) != 0:
        return {"kind": "disk", "why": f"unshare(CLONE_NEWNS): {os.strerror(ctypes.get_errno())}"}
    if _libc.mount(None, b"/", None, ctypes.c_ulong(_MS_REC | _MS_PRIVATE), None) != 0:
        return {"kind": "disk", "why": f"mount --make-rprivate /: "
                f"{os.strerror(ctypes.get_errno())}"}
    os.makedirs(target, mode=0o700, exist_ok=True)
    opts = f"size={size},nr_inodes={int(inodes)},mode=0700".encode()
    flags = ctypes.c_ulong(_MS_NOSUID | _MS_NODEV | _MS_NOEXEC)
    if _libc.mount(b"evonav-scratch", os.fsencode(target), b"tmpfs", flags, opts) != 0:
        return {"kind": "disk", "why": f"mount tmpfs: {os.strerror(ctypes.get_errno())}"}
    return desc


__all__ = ["landlock", "install_seccomp", "seccomp_program", "DENIED_SYSCALLS",
           "private_scratch"]
