"""Evaluating untrusted reward candidates: a pool of worker processes that run every candidate
in a fresh confined process, and the same protection for candidates inside RL training.

Layers, outermost first (threat model and what each stops: ``docs/security.md``):

1. **The OS** (:mod:`evonav.rewards.confine`): each worker is a fresh ``python -I`` fork server
   in its own session that never runs candidate code; every candidate gets a fresh child that,
   before the candidate's source is compiled, applies rlimits (address space, CPU, no new
   descriptors, no file writes, no processes), a network namespace, its worker slot's own uid
   (when root), no-new-privs, Landlock (read-only filesystem, writes only in its scratch folder,
   no TCP, signals scoped) and a seccomp filter (no exec, fork, ptrace, sockets, setuid, ...).
   The child answers and exits, so no process ever runs two candidates.
2. **Time**: a per-call and per-evaluation SIGALRM timer inside the child (typed ``timeout``
   with the line that was running); the server's watchdog kills a child whose call stays in one
   C routine past the per-call limit; in the parent a hard deadline after which the worker's
   whole process group is SIGKILLed and the worker replaced.
3. **The namespace** (:mod:`evonav.rewards.namespace`): restricted builtins, curated math/numpy.
4. **The AST allowlist** (:mod:`evonav.rewards.validate`), checked in the parent and again in
   the child; it gives the LLM clear errors, the OS layer does not depend on it.

Results come back as JSON + raw float64 (never pickle), size- and depth-checked, so a subverted
child cannot execute code in the parent. A child that dies is a ``crash`` of that candidate
only; a worker server that dies is replaced; the pool keeps going.

Typical use (Stage I)::

    batch = EpisodeBatch.from_records(records)          # pack once
    with SandboxPool(workers=2) as pool:
        results = pool.evaluate_many([cand_a, cand_b], batch)
        for r in results:
            r.rewards   # list of (T_i,) float64 arrays, or None with r.error set

Inside RL training (the worker process confined by
``evonav.rl.confinement.confine_training`` first)::

    reward = GuardedReward(cand)           # compile once (module body runs confined)
    r = reward(inst, traj)                 # float, or raises CandidateError

Modules, by job (every name below is re-exported here, so ``from evonav.rewards.sandbox import
...`` keeps working):

- :mod:`evonav.rewards.sandbox_limits`: :class:`SandboxLimits`, :func:`apply_process_limits`;
- :mod:`evonav.rewards.pool`: :class:`SandboxPool`, :class:`EvalResult`, :func:`smoke_test`;
- :mod:`evonav.rewards.worker_proc`: the parent's side of one worker process and its channel;
- :mod:`evonav.rewards.guarded`: :class:`GuardedReward` (a candidate inside the current process).
"""

from __future__ import annotations

from evonav.rewards.guarded import HARD_CALL_GRACE_S, GuardedReward
from evonav.rewards.pool import EvalResult, SandboxPool, _as_batch, smoke_test
from evonav.rewards.sandbox_limits import LimitReport, SandboxLimits, apply_process_limits
from evonav.rewards.worker_proc import (_BOOT, _MAX_HEADER, _PKG_ROOT, WorkerDead,
                                        WorkerDeadline, WorkerProc, signal_name)

# the names these had when they lived here
_WorkerProc = WorkerProc
_Deadline = WorkerDeadline
_Dead = WorkerDead
_signal_name = signal_name

__all__ = [
    "SandboxLimits", "EvalResult", "SandboxPool", "smoke_test", "GuardedReward",
    "apply_process_limits", "LimitReport",
]
