"""Confinement of a training process that runs a candidate reward: :func:`confine_training`
applies the OS layers of :func:`evonav.rewards.confine.confine` in the training profile (writes
only beneath the run folder, threads allowed, larger files and address space, see
:data:`TRAIN_FSIZE_MB`, :data:`TRAIN_BASE_MB`). Called by the training worker
(:mod:`evonav.rl.workers`) before the candidate's source is loaded; irreversible.

Everything this module imports at its top is loaded with :mod:`evonav.rl.train` (the
forkserver preloads it, unconfined); the confinement modules themselves are imported inside
:func:`confine_training`, before ``confine()`` runs, as they always were.
"""

from __future__ import annotations

import os
from typing import Any, Sequence

from evonav.rl.reward_spec import limits_obj

#: Files a confined training process may still write (model.zip, CSVs, TensorBoard events), MiB.
TRAIN_FSIZE_MB = 2048.0
#: Address space a training process may add on top of the candidate allowance
#: (``SandboxLimits.memory_mb``) for the env, the model and the rollout buffers, MiB.
TRAIN_BASE_MB = 1536.0
#: Threads (tasks) a confined training process may have at once: RLIMIT_NPROC of its slot's uid
#: (torch, OpenMP and CUDA start a few dozen at most).
TRAIN_MAX_TASKS = 256


def confine_training(limits: Any, *, outdir: str | os.PathLike | None = None,
                     write_dirs: Sequence[str] = (), device: str = "cpu",
                     uid: int | None = None) -> dict[str, Any]:
    """Confine this (worker) process for training with a candidate reward; irreversible.

    The same OS layers as the Stage I candidate processes (:func:`evonav.rewards.confine.confine`),
    in the training profile: writes only beneath ``outdir`` (model, logs) and ``write_dirs``
    (the result file, also the scratch folder of numba functions decorated from now on), threads
    allowed (forks still denied), files up to
    :data:`TRAIN_FSIZE_MB`, 64 spare descriptors, address space = now + ``memory_mb`` +
    :data:`TRAIN_BASE_MB` (none on CUDA, whose driver reserves huge virtual ranges; the GPU
    device files stay readable and writeable). ``uid``: the worker slot's uid when started as
    root (None: keep the uid). Call it before the candidate's source is executed. numba cache
    saves become best-effort (:func:`evonav.rl.jitcache.readonly_jit_cache`): a kernel first
    compiled here stays in memory instead of failing on the read-only ``__pycache__``.

    Returns the :class:`~evonav.rewards.confine.ConfineReport` as a dict.
    """
    from evonav.rewards.confine import confine, gpu_device_files

    lim = limits_obj(limits) if limits is not None else None
    if lim is None:
        from evonav.rewards.sandbox import SandboxLimits

        lim = SandboxLimits()
    cuda = str(device).startswith("cuda")
    dirs = [str(outdir)] if outdir is not None else []
    dirs += [str(d) for d in write_dirs]
    use_uid = uid if getattr(lim, "drop_privileges", True) else None
    if getattr(lim, "test_skip_ast_check", False):
        from evonav.rewards.validate import disable_checks_for_tests

        disable_checks_for_tests()
    rep = confine(require=str(getattr(lim, "require", "auto")), uid=use_uid, write_dirs=dirs,
                  device_files=gpu_device_files() if cuda else (),
                  memory_mb=None if cuda else float(lim.memory_mb) + TRAIN_BASE_MB,
                  memory_cap_mb=None if cuda else float(lim.memory_cap_mb),
                  fsize_mb=TRAIN_FSIZE_MB, spare_fds=64, allow_threads=True,
                  max_tasks=TRAIN_MAX_TASKS)
    if cuda:
        rep.notes.append("CUDA: no RLIMIT_AS (the driver reserves large virtual ranges)")
    from evonav.rl.jitcache import readonly_jit_cache

    jit = readonly_jit_cache(write_dirs[0] if write_dirs else None)
    rep.notes.append(f"numba cache: saves best-effort (read-only project), new functions cache "
                     f"in {jit['cache_dir']}")
    return rep.to_dict()


__all__ = ["TRAIN_FSIZE_MB", "TRAIN_BASE_MB", "TRAIN_MAX_TASKS", "confine_training"]
