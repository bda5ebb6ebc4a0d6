"""Resource limits of the reward sandbox: :class:`SandboxLimits` (memory, CPU and wall-clock
budgets, reward bound, worker start-up, confinement strictness and uid range; params
``sandbox:``) and :func:`apply_process_limits`, which confines the *calling* process with them
(the in-process path: a process that runs a :class:`~evonav.rewards.guarded.GuardedReward`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Mapping

import numpy as np

from evonav.rewards import oslimits
from evonav.rewards.confine import DEFAULT_UID_BASE, MAX_SLOTS
from evonav.rewards.oslimits import LimitReport
from evonav.rewards.timers import WALL_FACTOR


@dataclass(frozen=True)
class SandboxLimits:
    """Resource limits for evaluating one candidate.

    Attributes:
        memory_mb: address space a candidate may allocate on top of the worker's own
            (interpreter + NumPy + loaded episodes), MiB. Beyond it: ``memory``.
        cpu_s: CPU seconds per evaluation, enforced by the kernel (RLIMIT_CPU; None:
            ``eval_timeout_s + 10``). Beyond it: ``timeout``.
        call_timeout_s: CPU seconds per reward call (the candidate process's own CPU time, so
            a busy machine does not fail a candidate). Beyond it: ``timeout``.
        eval_timeout_s: CPU seconds per evaluation (all calls on all episodes, plus executing
            the module body). Beyond it: ``timeout``.
        wall_factor: the wall-clock backstops are this many times ``call_timeout_s`` and
            ``eval_timeout_s``: they end code that waits without computing, and bound how long
            the parent waits for a worker on a starved machine.
        max_abs_reward: largest accepted ``abs(reward)``; larger is ``magnitude``.
        startup_timeout_s: seconds to wait for a new worker to come up.
        kill_grace_s: extra seconds the parent waits past the wall-clock backstop
            (``wall_factor * eval_timeout_s``) before it kills
            the worker's process group (a candidate stuck in C code ignores the timer).
        load_timeout_s: seconds allowed to send an episode batch to a worker.
        memory_cap_mb: hard RLIMIT_AS of a worker, MiB (cannot be raised once set).
        drop_privileges: when the parent runs as root, each candidate process switches to its
            worker slot's own uid (``uid_base + slot``, see :mod:`evonav.rewards.confine`).
        recursion_limit: Python recursion limit inside workers.
        smoke_states: number of synthetic states :func:`smoke_test` uses.
        require: ``"auto"`` (use every confinement layer the system offers, report the rest)
            or ``"strict"`` (refuse to start without all of them); params ``sandbox.require``.
        uid_base: first uid of the sandbox range (params ``sandbox.uid_base``).
        test_skip_ast_check: test-only: switch the AST allowlist off inside the workers (the
            OS-layer-only tests); never set from params.
        idle_s: seconds an evaluation may spend *sleeping* in total (waiting without computing
            and without being starved: wall time - CPU time - run-queue wait, measured by the
            server from ``/proc``) before its process is killed (``timeout``); None:
            ``eval_timeout_s``. One waiting candidate delays its generation by at most this.
        scratch_mb, scratch_inodes: size and inode caps of each worker's private scratch
            filesystem (a tmpfs in the worker's own mount namespace, when root).
    """

    memory_mb: float = 1024.0
    cpu_s: float | None = None
    call_timeout_s: float = 1.0
    eval_timeout_s: float = 300.0
    wall_factor: float = WALL_FACTOR
    max_abs_reward: float = 1e6
    startup_timeout_s: float = 60.0
    kill_grace_s: float = 5.0
    load_timeout_s: float = 120.0
    memory_cap_mb: float = 16384.0
    drop_privileges: bool = True
    recursion_limit: int = 1000
    smoke_states: int = 16
    require: str = "auto"
    uid_base: int = DEFAULT_UID_BASE
    test_skip_ast_check: bool = False
    idle_s: float | None = None
    scratch_mb: float = 64.0
    scratch_inodes: int = 4096

    def __post_init__(self) -> None:
        for name in ("memory_mb", "call_timeout_s", "eval_timeout_s", "max_abs_reward",
                     "startup_timeout_s", "load_timeout_s", "memory_cap_mb"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v > 0 and np.isfinite(v)):
                raise ValueError(f"SandboxLimits.{name} must be a positive finite number, got {v!r}")
        if self.cpu_s is not None and not self.cpu_s > 0:
            raise ValueError(f"SandboxLimits.cpu_s must be > 0 or None, got {self.cpu_s!r}")
        if not (isinstance(self.wall_factor, (int, float)) and 1 <= self.wall_factor < 1e6):
            raise ValueError(f"SandboxLimits.wall_factor must be a number >= 1, got "
                             f"{self.wall_factor!r}")
        if self.kill_grace_s < 0:
            raise ValueError("SandboxLimits.kill_grace_s must be >= 0")
        if self.idle_s is not None and not (isinstance(self.idle_s, (int, float))
                                            and self.idle_s > 0):
            raise ValueError(f"SandboxLimits.idle_s must be > 0 or None, got {self.idle_s!r}")
        if not (self.scratch_mb > 0 and isinstance(self.scratch_inodes, int)
                and self.scratch_inodes >= 16):
            raise ValueError("SandboxLimits.scratch_mb must be > 0 and scratch_inodes >= 16")
        if self.recursion_limit < 50:
            raise ValueError("SandboxLimits.recursion_limit must be >= 50")
        if self.smoke_states < 1:
            raise ValueError("SandboxLimits.smoke_states must be >= 1")
        if self.require not in ("auto", "strict"):
            raise ValueError(f"SandboxLimits.require must be 'auto' or 'strict', got "
                             f"{self.require!r}")
        if not (isinstance(self.uid_base, int) and 1000 <= self.uid_base < 2**31 - MAX_SLOTS):
            raise ValueError(f"SandboxLimits.uid_base must be an int >= 1000, got "
                             f"{self.uid_base!r}")

    def for_eval(self, budget_s: float | None) -> dict[str, float]:
        """The per-evaluation limits sent to a worker (``budget_s`` overrides eval_timeout_s)."""
        if budget_s is not None and not budget_s > 0:
            raise ValueError(f"budget_s must be > 0, got {budget_s!r}")
        ev = float(budget_s) if budget_s is not None else self.eval_timeout_s
        cpu = self.cpu_s if self.cpu_s is not None else ev + 10.0
        return {"memory_mb": self.memory_mb, "cpu_s": cpu, "call_timeout_s": self.call_timeout_s,
                "idle_s": float(self.idle_s) if self.idle_s is not None else ev,
                "eval_timeout_s": ev, "wall_factor": float(self.wall_factor),
                "max_abs_reward": self.max_abs_reward}

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def apply_process_limits(limits: SandboxLimits | Mapping[str, Any] | None = None, *,
                         cpu_s: float | None = None, drop_privileges: bool | None = None,
                         spare_fds: int = 0, allow_threads: bool = False,
                         fsize_mb: float = 0.0) -> LimitReport:
    """Confine the *calling* process for running candidates in it (irreversible).

    The sandbox workers do this themselves. A process that runs a :class:`GuardedReward`
    inside RL training calls it once at start, **after** it has imported everything, started
    its thread pools (``torch.set_num_threads``; or pass ``allow_threads=True``) and opened the
    files and pipes it needs (``spare_fds`` more may be opened later). Details and what holds as
    root: :mod:`evonav.rewards.oslimits`.

    Args:
        limits: uses ``memory_mb`` (address-space allowance above the current size),
            ``memory_cap_mb`` and ``drop_privileges``; a mapping is turned into
            :class:`SandboxLimits`. None: defaults.
        cpu_s: CPU-second allowance from now (None: no CPU limit; a training run's length is
            the caller's to bound, e.g. by the training executor's wall-clock timeout).
        drop_privileges: override ``limits.drop_privileges`` (a training process that writes
            into root-owned directories must keep root: pass False; then the no-fork limit does
            not bind and only the Python-level checks keep ``os`` out of reach).
        spare_fds: additional file descriptors the process may still open.
        allow_threads: do not set RLIMIT_NPROC (threads count against it).
        fsize_mb: largest file the process may write (0: none; a training process that saves
            checkpoints passes a cap).

    Returns:
        What was applied (:class:`~evonav.rewards.oslimits.LimitReport`).
    """
    if limits is None:
        limits = SandboxLimits()
    elif isinstance(limits, Mapping):
        limits = SandboxLimits(**dict(limits))
    elif not isinstance(limits, SandboxLimits):
        raise TypeError(f"limits must be SandboxLimits, a mapping or None, got "
                        f"{type(limits).__name__}")
    drop = limits.drop_privileges if drop_privileges is None else bool(drop_privileges)
    return oslimits.apply_process_limits(
        memory_mb=limits.memory_mb, cpu_s=cpu_s, memory_cap_mb=limits.memory_cap_mb,
        drop_privileges=drop, spare_fds=spare_fds, allow_threads=allow_threads,
        fsize_mb=fsize_mb)


__all__ = ["SandboxLimits", "apply_process_limits", "LimitReport"]
