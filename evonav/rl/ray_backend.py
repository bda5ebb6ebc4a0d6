"""The Ray backend of :func:`evonav.rl.workers.run_trainings` (opt-in, ``backend="ray"``).

Needs the ``ray`` package (in ``environment.lock``; elsewhere ``pip install evonav[ray]``). Usage
stats are switched off (``RAY_USAGE_STATS_ENABLED=0``) before ``ray`` is imported; ``address``
and the per-task ``num_cpus`` / ``num_gpus`` come from the arguments. Each Ray task
(:func:`ray_entry`) starts the same isolated worker process as the local backend on its node
(:func:`evonav.rl.workers.run_isolated`); a lost Ray task fails only its own training.

Where Ray runs (``docs/ray.md``): with an ``address`` it joins that cluster; without one it joins
the cluster of a Ray job (``RAY_ADDRESS``, which Ray sets for a submitted job's driver), or else
starts a private instance on this machine in Ray's single-machine mode
(:func:`loopback_only`), whose processes bind and advertise 127.0.0.1 only.

A training whose node or worker was lost (:data:`LOST_ERRORS`: the node died, the worker
crashed, its result object was lost, Ray's memory monitor killed it) is submitted again, at
most :data:`LOST_RETRIES` times; each lost attempt is recorded in the result's
``extra["ray_lost"]``. Past that, or for any other Ray error, the training ends as a typed
infrastructure failure (:func:`ray_failure`: kind ``"crash"``, or ``"internal"`` when
:func:`ray_entry` itself raised), which a rerun of the stage trains again
(:func:`evonav.rl.tasks.infrastructure_failure`).
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from dataclasses import asdict
from typing import Any, Callable, Iterator

from evonav.rl.tasks import TrainTask, result_meta
from evonav.rl.train import EnvFactory, TrainResult

#: ``ray.exceptions`` classes (by name; subclasses count) that say a task's node or worker was
#: lost rather than that its training failed: the task is worth submitting again.
LOST_ERRORS = ("NodeDiedError", "WorkerCrashedError", "LocalRayletDiedError", "ObjectLostError",
               "OutOfMemoryError")

#: Times a lost training is submitted again (so at most ``1 + LOST_RETRIES`` attempts).
LOST_RETRIES = 2

#: Ray's switch for its single-machine mode (the default on Windows and macOS): "0" makes every
#: address Ray picks for itself 127.0.0.1 (:func:`loopback_only`).
SINGLE_MACHINE_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


def ray_available() -> bool:
    """True when the optional ``ray`` package can be imported."""
    import importlib.util

    return importlib.util.find_spec("ray") is not None


@contextmanager
def loopback_only() -> Iterator[None]:
    """Ray's single-machine mode for a ``ray.init`` that starts an instance: its processes bind
    and advertise 127.0.0.1 only. (Ray rewrites an explicit ``_node_ip_address="127.0.0.1"``
    to the machine's outward address unless this mode is on.) Set in the environment, which
    the instance's processes inherit, and in Ray's already-imported constant; both are put
    back on exit, once the instance runs."""
    try:
        from ray._private import ray_constants
    except ImportError:  # pragma: no cover - a Ray without the constant: the variable alone
        ray_constants = None
    old_env = os.environ.get(SINGLE_MACHINE_ENV)
    old_const = getattr(ray_constants, "ENABLE_RAY_CLUSTER", None)
    os.environ[SINGLE_MACHINE_ENV] = "0"
    if old_const is not None:
        ray_constants.ENABLE_RAY_CLUSTER = False
    try:
        yield
    finally:
        if old_env is None:
            os.environ.pop(SINGLE_MACHINE_ENV, None)
        else:
            os.environ[SINGLE_MACHINE_ENV] = old_env
        if old_const is not None:
            ray_constants.ENABLE_RAY_CLUSTER = old_const


def run_ray(todo: list[TrainTask], finish: Callable[[TrainTask, TrainResult], None], *,
            limits: Any, torch_threads: int | None, env_factory: EnvFactory | None,
            timeout_s: float | None, start_method: str, address: str | None, num_cpus: float,
            num_gpus: float | None, retries: int = LOST_RETRIES) -> None:
    """Run ``todo`` as Ray tasks (one isolated worker each, ``num_cpus`` / ``num_gpus`` per
    task); call ``finish(task, result)`` on the driver as each one ends. Joins the cluster at
    ``address`` (or ``RAY_ADDRESS``), else starts a loopback-only local instance (and shuts
    it down after); an already initialised Ray is used as it is. A lost task is submitted
    again up to ``retries`` times."""
    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
    try:
        import ray
    except ImportError as e:
        raise RuntimeError("the Ray backend needs the optional 'ray' package: "
                           "pip install 'evonav[ray]'") from e
    if num_gpus is None:
        import torch

        num_gpus = 1.0 if torch.cuda.is_available() else 0.0
    started_here = False
    if not ray.is_initialized():
        init_kw: dict[str, Any] = dict(include_dashboard=False, log_to_driver=False,
                                       runtime_env={"env_vars": {"RAY_USAGE_STATS_ENABLED": "0"}})
        if address is not None or os.environ.get("RAY_ADDRESS"):
            ray.init(address=address, **init_kw)
        else:
            with loopback_only():
                ray.init(_node_ip_address="127.0.0.1", **init_kw)
        started_here = True
    try:
        remote = ray.remote(num_cpus=num_cpus, num_gpus=num_gpus, max_retries=0)(ray_entry)
        jobs = []
        for t in todo:
            # a GPU task trains on the GPU, a CPU task on the CPU
            opts = dict(t.options)
            if num_gpus and "device" not in opts and t.device == "cpu":
                opts["device"] = "auto"
            task = TrainTask(**{**asdict(t), "options": opts}) if opts != dict(t.options) else t
            jobs.append((t, task))
        drive(ray, jobs, lambda task: remote.remote(task, limits, torch_threads, env_factory,
                                                    timeout_s, start_method),
              finish, retries=retries)
    finally:
        if started_here:
            ray.shutdown()


def drive(ray: Any, jobs: list[tuple[TrainTask, TrainTask]], submit: Callable[[TrainTask], Any],
          finish: Callable[[TrainTask, TrainResult], None], *, retries: int) -> None:
    """Submit each ``(task, submitted)`` pair (``submit(submitted)`` gives its object ref),
    hand every result to ``finish(task, result)`` as it comes, and submit a lost one again
    (at most ``retries`` times; its lost attempts go to ``extra["ray_lost"]``)."""
    pending = {submit(sub): (task, sub) for task, sub in jobs}
    lost: dict[str, list[dict[str, str]]] = {}
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        task, sub = pending.pop(done[0])
        try:
            res = TrainResult.from_dict(ray.get(done[0]))
        except Exception as e:  # noqa: BLE001 - a lost Ray worker fails only its task
            history = lost.setdefault(task.task_id, [])
            if is_lost(ray, e):
                history.append({"error": type(e).__name__, "message": str(e)[:500]})
                if len(history) <= retries:
                    pending[submit(sub)] = (task, sub)
                    continue
            res = ray_failure(ray, task, e, attempts=len(history) + (not is_lost(ray, e)))
        if lost.get(task.task_id):
            res.extra["ray_lost"] = lost[task.task_id]
        finish(task, res)


def is_lost(ray: Any, err: BaseException) -> bool:
    """Whether ``err`` (from ``ray.get``) says the task's node or worker was lost."""
    kinds = tuple(c for c in (getattr(ray.exceptions, n, None) for n in LOST_ERRORS)
                  if isinstance(c, type))
    return isinstance(err, kinds)


def ray_failure(ray: Any, task: TrainTask, err: BaseException, *, attempts: int) -> TrainResult:
    """The typed infrastructure failure of a training whose Ray task ended with ``err``: kind
    ``"internal"`` when :func:`ray_entry` raised (``RayTaskError``: the node could not run
    the worker), else ``"crash"``; ``failure["ray_error"]`` names the Ray error."""
    task_error = getattr(ray.exceptions, "RayTaskError", None)
    if isinstance(task_error, type) and isinstance(err, task_error):
        cause = getattr(err, "cause", None) or err
        res = TrainResult.failed("internal", f"the Ray task raised {type(cause).__name__}: "
                                 f"{str(cause)[:500]}", **result_meta(task))
    elif is_lost(ray, err):
        res = TrainResult.failed("crash", f"the training's Ray node or worker was lost "
                                 f"{attempts} times; last: {type(err).__name__}: "
                                 f"{str(err)[:500]}", **result_meta(task))
    else:
        res = TrainResult.failed("crash", f"Ray task failed: {type(err).__name__}: "
                                 f"{str(err)[:500]}", **result_meta(task))
    res.failure["ray_error"] = type(err).__name__
    res.failure["attempts"] = int(attempts)
    return res


def ray_entry(task: TrainTask, limits: Any, torch_threads: int | None,
              env_factory: EnvFactory | None, timeout_s: float | None,
              start_method: str) -> dict[str, Any]:
    """Body of one Ray task: the training in a fresh isolated worker on this node, its
    :class:`~evonav.rl.train.TrainResult` as a dict (``extra["ray_node_id"]``: the node)."""
    from evonav.rl.workers import run_isolated

    res = run_isolated(task, limits=limits, torch_threads=torch_threads,
                       env_factory=env_factory, timeout_s=timeout_s, start_method=start_method)
    try:
        import ray

        res.extra["ray_node_id"] = ray.get_runtime_context().get_node_id()
    except Exception:  # noqa: BLE001 - provenance only
        pass
    return res.to_dict()


__all__ = ["LOST_ERRORS", "LOST_RETRIES", "SINGLE_MACHINE_ENV", "ray_available", "loopback_only",
           "run_ray", "drive", "is_lost", "ray_failure", "ray_entry"]
