"""The Ray backend of :func:`evonav.rl.workers.run_trainings` (opt-in, ``backend="ray"``).

Needs the optional ``ray`` package (``pip install evonav[ray]``). Usage stats are switched off
(``RAY_USAGE_STATS_ENABLED=0``) before ``ray`` is imported; ``address`` and the per-task
``num_cpus`` / ``num_gpus`` come from the arguments. Each Ray task (:func:`ray_entry`) starts
the same isolated worker process as the local backend on its node
(:func:`evonav.rl.workers.run_isolated`); a lost Ray task fails only its own training.
"""

from __future__ import annotations

import os
from dataclasses import asdict
from typing import Any, Callable

from evonav.rl.tasks import TrainTask, result_meta
from evonav.rl.train import EnvFactory, TrainResult

def ray_available() -> bool:
    """True when the optional ``ray`` package can be imported."""
    import importlib.util

    return importlib.util.find_spec("ray") is not None


def run_ray(todo: list[TrainTask], finish: Callable[[TrainTask, TrainResult], None], *,
            limits: Any, torch_threads: int | None, env_factory: EnvFactory | None,
            timeout_s: float | None, start_method: str, address: str | None, num_cpus: float,
            num_gpus: float | None) -> None:
    """Run ``todo`` as Ray tasks (one isolated worker each, ``num_cpus`` / ``num_gpus`` per
    task); call ``finish(task, result)`` on the driver as each one ends. Starts a local Ray
    instance (and shuts it down after) unless one is initialised or ``address`` names one."""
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
        if address is not None:
            init_kw["address"] = address
        ray.init(**init_kw)
        started_here = True
    try:
        remote = ray.remote(num_cpus=num_cpus, num_gpus=num_gpus, max_retries=0)(ray_entry)
        refs = {}
        for t in todo:
            # a GPU task trains on the GPU, a CPU task on the CPU
            opts = dict(t.options)
            if num_gpus and "device" not in opts and t.device == "cpu":
                opts["device"] = "auto"
            task = TrainTask(**{**asdict(t), "options": opts}) if opts != dict(t.options) else t
            refs[remote.remote(task, limits, torch_threads, env_factory, timeout_s, start_method)] = t
        while refs:
            done, _ = ray.wait(list(refs), num_returns=1)
            ref = done[0]
            task = refs.pop(ref)
            try:
                res = TrainResult.from_dict(ray.get(ref))
            except Exception as e:  # noqa: BLE001 - a lost Ray worker fails only its task
                res = TrainResult.failed("crash", f"Ray task failed: {type(e).__name__}: {e}",
                                         **result_meta(task))
            finish(task, res)
    finally:
        if started_here:
            ray.shutdown()


def ray_entry(task: TrainTask, limits: Any, torch_threads: int | None,
              env_factory: EnvFactory | None, timeout_s: float | None,
              start_method: str) -> dict[str, Any]:
    """Body of one Ray task: the training in a fresh isolated worker on this node, its
    :class:`~evonav.rl.train.TrainResult` as a dict."""
    from evonav.rl.workers import run_isolated

    return run_isolated(task, limits=limits, torch_threads=torch_threads,
                        env_factory=env_factory, timeout_s=timeout_s,
                        start_method=start_method).to_dict()


__all__ = ["ray_available", "run_ray", "ray_entry"]
