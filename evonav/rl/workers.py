"""Run several trainings in parallel: a local process pool (default) or Ray (opt-in).

Each training runs in its own fresh worker process (``forkserver`` or ``spawn`` start method). The
process confines itself first (rlimits, network namespace, its slot's own uid when started as
root, no-new-privs, Landlock with writes only beneath its run folder, seccomp; see
:mod:`evonav.rewards.confine` and ``docs/security.md``), before the candidate's source is
loaded, so the confinement holds for the module body and the whole learning loop and dies with
the process; a crashing, runaway or hostile training takes only itself down. Results come back per
task; failures are :class:`~evonav.rl.train.TrainResult` objects with ``ok=False`` and a
``failure`` dict (``kind`` is the candidate's error kind, or ``"crash"`` / ``"timeout"`` /
``"memory"``; ``"internal"`` only for a failure of the worker itself with a builtin reward, or a
refused confinement).

Checkpoints: every finished task (success or failure) is written to
``checkpoint_dir/<task_id>.json`` together with a fingerprint of the task. Re-running the same
task list with the same ``checkpoint_dir`` skips every task whose checkpoint matches, so a stage
that was killed resumes where it stopped; ``retry_failed`` (e.g. :func:`infrastructure_failure`)
reruns stored failures that were not the candidate's doing.

Ray: ``backend="ray"`` needs the optional ``ray`` package (``pip install evonav[ray]``). Usage
stats are switched off (``RAY_USAGE_STATS_ENABLED=0``) before ``ray`` is imported; ``address``
and the per-task ``num_cpus`` / ``num_gpus`` come from the arguments. Each Ray task starts the
same isolated worker process as the local backend on its node.

Parts: the task, its fingerprint and checkpoint file (:mod:`evonav.rl.tasks`), the isolated worker
process (:mod:`evonav.rl.isolated`), the local pool (:mod:`evonav.rl.local_pool`) and the Ray
backend (:mod:`evonav.rl.ray_backend`); this module is the front door (:func:`run_trainings`,
:func:`run_isolated`) and re-exports their names.
"""

from __future__ import annotations

import os
from typing import Any, Callable, Literal, Mapping, Sequence

from evonav import progress
from evonav.rl.isolated import (MAX_RESULT_BYTES, Running, child_main, collect_result,
                                exit_description, kill_process, start_process, warm_simulator)
from evonav.rl.local_pool import FORKSERVER_PRELOAD, limits_or_default, run_local
from evonav.rl.ray_backend import ray_available, ray_entry, run_ray
from evonav.rl.tasks import (DEVICES, INFRA_KINDS, WALL_CLOCK_LIMIT, TrainTask, checkpoint_path,
                             infrastructure_failure, load_checkpoint, result_meta,
                             save_checkpoint)
from evonav.rl.train import EnvFactory, TrainResult

# the names these had when they lived here (run_trainings calls the backends by these names)
_result_meta = result_meta
_child_main = child_main
_warm_simulator = warm_simulator
_exit_description = exit_description
_Running = Running
_start = start_process
_kill = kill_process
_collect = collect_result
_limits_or_default = limits_or_default
_run_local = run_local
_run_ray = run_ray
_ray_entry = ray_entry


def run_isolated(task: TrainTask, *, limits: Any = None, torch_threads: int | None = 1,
                 env_factory: EnvFactory | None = None, timeout_s: float | None = None,
                 start_method: str = "forkserver") -> TrainResult:
    """Run one task in a fresh worker process and wait for it (used by the Ray backend)."""
    out = run_trainings([task], max_workers=1, limits=limits, torch_threads=torch_threads,
                        env_factory=env_factory, timeout_s=timeout_s, start_method=start_method)
    return out[task.task_id]


def run_trainings(
    tasks: Sequence[TrainTask],
    *,
    backend: Literal["process", "ray"] = "process",
    max_workers: int = 2,
    checkpoint_dir: str | os.PathLike | None = None,
    limits: Any = None,
    torch_threads: int | None = 1,
    env_factory: EnvFactory | None = None,
    timeout_s: float | None = None,
    start_method: str = "forkserver",
    on_result: Callable[[TrainTask, TrainResult], None] | None = None,
    ray_address: str | None = None,
    ray_num_cpus: float = 1.0,
    ray_num_gpus: float | None = None,
    retry_failed: Callable[[Mapping[str, Any]], bool] | None = None,
) -> dict[str, TrainResult]:
    """Run ``tasks`` in parallel; return ``{task_id: TrainResult}`` in task order.

    :param tasks: the trainings (ids must be unique).
    :param backend: "process" (local pool of fresh worker processes) or "ray".
    :param max_workers: concurrent trainings (process backend).
    :param checkpoint_dir: where finished results are stored / reused (None: no checkpoints).
    :param limits: reward-sandbox limits (``SandboxLimits`` or dict; None = the defaults). Every
        worker process confines itself (:func:`evonav.rl.confinement.confine_training`: the OS
        layers of :mod:`evonav.rewards.confine`, its slot's uid when started as root) before
        anything of the task runs, so the candidate's module body already runs confined.
    :param torch_threads: ``torch.set_num_threads`` in each worker.
    :param env_factory: picklable (module-level) env factory for ``train_candidate``.
    :param timeout_s: wall-clock limit per training; past it the worker is killed and the task
        fails with kind "timeout".
    :param start_method: "forkserver" or "spawn" (never "fork": torch threads do not survive it).
    :param on_result: called in the parent as each task finishes (after its checkpoint is written).
    :param ray_address: Ray cluster address (None: start a local instance).
    :param ray_num_cpus, ray_num_gpus: per-task resource request; ``ray_num_gpus=None`` asks for
        one GPU when CUDA is present on the driver, else none.
    :param retry_failed: a checkpointed failure for which ``retry_failed(failure)`` is true runs
        again (None: every checkpoint is reused; the protocol passes
        :func:`infrastructure_failure`).
    """
    tasks = list(tasks)
    ids = [t.task_id for t in tasks]
    if len(set(ids)) != len(ids):
        dup = sorted({i for i in ids if ids.count(i) > 1})
        raise ValueError(f"duplicate task ids: {dup}")
    if start_method not in ("forkserver", "spawn"):
        raise ValueError(f"start_method must be 'forkserver' or 'spawn', got {start_method!r}")
    if max_workers < 1:
        raise ValueError("max_workers must be >= 1")
    if backend not in ("process", "ray"):
        raise ValueError(f"backend must be 'process' or 'ray', got {backend!r}")

    results: dict[str, TrainResult] = {}
    todo: list[TrainTask] = []
    for t in tasks:
        cached = (load_checkpoint(checkpoint_dir, t, retry_failed=retry_failed)
                  if checkpoint_dir is not None else None)
        if cached is not None:
            cached.extra["from_checkpoint"] = True
            results[t.task_id] = cached
        else:
            todo.append(t)

    track = progress.trainings(tasks, todo)

    def finish(task: TrainTask, res: TrainResult) -> None:
        if checkpoint_dir is not None:
            save_checkpoint(checkpoint_dir, task, res)
        results[task.task_id] = res
        track.done(task, res)
        if on_result is not None:
            on_result(task, res)

    if todo:
        if backend == "ray":
            _run_ray(todo, finish, limits=limits, torch_threads=torch_threads,
                     env_factory=env_factory, timeout_s=timeout_s, start_method=start_method,
                     address=ray_address, num_cpus=ray_num_cpus, num_gpus=ray_num_gpus)
        else:
            _run_local(todo, finish, max_workers=max_workers, limits=limits,
                       torch_threads=torch_threads, env_factory=env_factory,
                       timeout_s=timeout_s, start_method=start_method)
    track.close()
    return {i: results[i] for i in ids}


__all__ = [
    "TrainTask", "run_trainings", "run_isolated", "load_checkpoint", "save_checkpoint",
    "infrastructure_failure", "INFRA_KINDS",
    "checkpoint_path", "ray_available",
]
