"""The local backend of :func:`evonav.rl.workers.run_trainings`: a pool of at most
``max_workers`` fresh worker processes (:mod:`evonav.rl.isolated`) on this machine.

Each task gets its own process (``forkserver``, which preloads :data:`FORKSERVER_PRELOAD`, or
``spawn``), its own private result folder and worker slot (the slot's uid when started as
root); the pool waits on the processes' sentinels, kills a worker at its wall-clock limit,
collects each result and hands it to ``finish`` as it comes. Interrupted, it stops its own
workers (finished results are already handed over).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from multiprocessing.connection import wait as mp_wait
from pathlib import Path
from typing import Any, Callable

from evonav.rl.channel import FrameReader
from evonav.rl.isolated import (RESULT_GRACE_S, Running, child_main, collect_result, kill_process,
                                start_process, watch)
from evonav.rl.tasks import TrainTask, result_meta
from evonav.rl.train import EnvFactory, TrainResult

#: Modules the forkserver imports once, before it forks training workers. ``torch._dynamo``
#: (imported lazily by the first optimizer) and the simulator (whose numba functions need a
#: writable cache folder when they are decorated) are loaded here, unconfined, because a
#: confined worker can write neither bytecode nor numba caches.
FORKSERVER_PRELOAD = ("torch", "torch._dynamo", "stable_baselines3", "sb3_contrib",
                      "evonav.rl.train", "evonav.rl.policies", "evonav.sim.env")


def run_local(todo: list[TrainTask], finish: Callable[[TrainTask, TrainResult], None], *,
              max_workers: int, limits: Any, torch_threads: int | None,
              env_factory: EnvFactory | None, timeout_s: float | None, start_method: str) -> None:
    """Run ``todo`` in fresh worker processes, at most ``max_workers`` at a time; call
    ``finish(task, result)`` in this process as each one ends (arguments as
    :func:`evonav.rl.workers.run_trainings`)."""
    import tempfile

    from evonav.rewards.confine import acquire_slot, check_requirement, release_slot, slot_uid

    lim = limits_or_default(limits)
    check_requirement(lim.require, lim.uid_base)  # strict: refuse here, once, clearly
    ctx = mp.get_context(start_method)
    if start_method == "forkserver":
        # Workers fork from a server that has already imported torch / SB3 (seconds per worker
        # saved); no torch thread pool exists yet at that point, so forking is safe.
        ctx.set_forkserver_preload(list(FORKSERVER_PRELOAD))
    pending = list(todo)
    running: list[Running] = []
    with tempfile.TemporaryDirectory(prefix="evonav-workers-") as tmp:
        try:
            while pending or running:
                while pending and len(running) < max_workers:
                    task = pending.pop(0)
                    rdir = Path(tmp) / task.task_id
                    rdir.mkdir(mode=0o700)
                    rf = rdir / "result.json"
                    slot = acquire_slot()
                    uid = slot_uid(slot, lim.uid_base) if os.geteuid() == 0 else None
                    r_conn, w_conn = ctx.Pipe(duplex=False)
                    p = ctx.Process(target=child_main, name=f"evonav-train-{task.task_id}",
                                    args=(task, str(rf), lim, torch_threads, env_factory, uid,
                                          w_conn))
                    try:
                        start_process(p)
                    except Exception as e:  # noqa: BLE001 - e.g. BrokenPipeError: a dead forkserver
                        release_slot(slot)
                        r_conn.close()
                        w_conn.close()
                        finish(task, TrainResult.failed(
                            "crash", f"could not start the training worker: {type(e).__name__}: "
                            f"{e}", **result_meta(task)))
                        continue
                    w_conn.close()  # the worker holds the only write end
                    reader = FrameReader(os.dup(r_conn.fileno()))
                    r_conn.close()
                    running.append(Running(task, p, rf, time.perf_counter(), slot,
                                           reader=reader, uid=uid))
                if not running:
                    continue
                now = time.perf_counter()
                ends = [r.result_at + RESULT_GRACE_S for r in running if r.result_at is not None]
                if timeout_s is not None:
                    ends += [r.started + timeout_s for r in running]
                wait_for = max(0.01, min([1.0] + [e - now for e in ends]))
                mp_wait([r.proc.sentinel for r in running]
                        + [r.reader.fd for r in running if not (r.reader.eof or r.reader.error)],
                        timeout=wait_for)
                still: list[Running] = []
                for r in running:
                    watch(r, time.perf_counter())
                    timed_out = (timeout_s is not None and r.proc.is_alive()
                                 and time.perf_counter() - r.started > timeout_s)
                    if timed_out:
                        kill_process(r.proc)
                    if r.proc.is_alive():
                        still.append(r)
                        continue
                    r.proc.join()
                    release_slot(r.slot)
                    try:
                        res = collect_result(r, timed_out, timeout_s)
                    except Exception as e:  # noqa: BLE001 - whatever a worker left behind
                        res = TrainResult.failed("crash", f"unreadable worker result: {e}",
                                                 **result_meta(r.task))
                    r.reader.close()
                    finish(r.task, res)
                running = still
        except BaseException:
            for r in running:  # interrupted: stop our own workers, keep finished checkpoints
                kill_process(r.proc)
                release_slot(r.slot)
                r.reader.close()
            raise


def limits_or_default(limits: Any) -> Any:
    """``limits`` as a ``SandboxLimits`` (None: the defaults; there is no unconfined path)."""
    from evonav.rewards.sandbox import SandboxLimits

    if limits is None:
        return SandboxLimits()
    if isinstance(limits, SandboxLimits):
        return limits
    return SandboxLimits(**dict(limits))


__all__ = ["FORKSERVER_PRELOAD", "run_local", "limits_or_default"]
