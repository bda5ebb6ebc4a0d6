"""The isolated training worker of :mod:`evonav.rl.workers`: the body of the fresh process one
training runs in, and the parent's handling of that process.

:func:`child_main` runs in the worker: it warms the simulator (:func:`warm_simulator`, numba
kernels compiled or loaded before confinement), confines the process
(:func:`evonav.rl.confinement.confine_training`), trains, and writes the
:class:`~evonav.rl.train.TrainResult` as JSON into its result file. It never raises. In the
parent, :func:`start_process` / :func:`kill_process` start and stop it, and
:func:`collect_result` turns what it left (a result file, or only an exit code) into a result:
a failure of kind ``"timeout"`` (wall clock), ``"crash"`` (died, or an oversized or unreadable
result file) or a typed reward-call timeout (SIGVTALRM).
"""

from __future__ import annotations

import json
import os
import signal
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from evonav.rl.tasks import WALL_CLOCK_LIMIT, TrainTask, result_meta
from evonav.rl.train import EnvFactory, TrainResult, as_reward_spec, train_candidate

#: Largest result file the parent reads from a worker (the worker is not trusted), bytes.
MAX_RESULT_BYTES = 16 << 20


def child_main(task: TrainTask, result_file: str, limits: Any, torch_threads: int | None,
               env_factory: EnvFactory | None, uid: int | None = None) -> None:
    """Body of a worker process: confinement first (before the candidate's source is even
    loaded), then the training, then the result file. Never raises."""
    t0, c0 = time.perf_counter(), time.process_time()
    conf: dict[str, Any] | None = None
    try:
        from evonav.rl.confinement import confine_training
        from evonav.rl.model import resolve_device

        device = resolve_device(str(task.train_kwargs().get("device", "cpu")))
        if env_factory is None:
            warm_simulator(task)
        rdir = os.path.dirname(result_file)
        os.environ["TMPDIR"] = rdir  # scratch of third-party code lands in a writable folder
        conf = confine_training(limits, outdir=task.outdir, write_dirs=[rdir], device=device,
                                uid=uid)
    except BaseException as e:  # noqa: BLE001 - strict mode refusal or a broken system
        res = TrainResult.failed("internal", f"confinement failed: {type(e).__name__}: {e}",
                                 **result_meta(task))
    else:
        try:
            res = train_candidate(task.reward, task.algo, task.policy, task.sim, task.steps,
                                  task.seed, task.outdir, torch_threads=torch_threads,
                                  env_factory=env_factory, **task.train_kwargs())
        except MemoryError:
            res = TrainResult.failed("memory", "the training ran out of its memory allowance",
                                     **result_meta(task))
        except BaseException as e:  # noqa: BLE001 - the worker reports everything
            kind = "exception" if as_reward_spec(task.reward).kind == "candidate" else "internal"
            res = TrainResult.failed(kind, f"{type(e).__name__}: {str(e)[:500]}",
                                     **result_meta(task))
            res.failure["detail"] = traceback.format_exc()[-4000:]
        res.extra["process_limits"] = conf
        from evonav.rl.jitcache import skipped_saves

        res.extra["jit_cache_skipped"] = skipped_saves()  # compiled in memory, file not written
    res.extra["worker_wall_s"] = round(time.perf_counter() - t0, 3)
    res.extra["worker_cpu_s"] = round(time.process_time() - c0, 3)
    res.extra["worker_pid"] = os.getpid()
    try:
        from evonav.runrecord import write_json

        write_json(result_file, res.to_dict())
    except BaseException:  # pragma: no cover - parent reports the missing file as a crash
        os._exit(3)


def warm_simulator(task: TrainTask) -> None:
    """Import every simulator module with numba kernels and run the vec env once before
    confinement (JIT-compiled or loaded from the cache, which a confined process could not
    write), with the builtin reward. Kernels this misses (rare branches, other type
    specialisations) compile in memory inside the worker: its cache saves are best-effort
    (:mod:`evonav.rl.jitcache`)."""
    try:
        import importlib

        import numpy as np

        for mod in ("orca", "orca_lp", "policies", "rewards", "scenarios", "world",
                    "world_kernels"):  # every @njit module, and the world
            importlib.import_module(f"evonav.sim.{mod}")

        from evonav.rl.envs import resolve_sim_config
        from evonav.sim.env import CrowdNavVecEnv

        env = CrowdNavVecEnv(1, resolve_sim_config(task.sim), reward="crowdnav", seed=0)
        env.reset()
        env.step(np.zeros((1,) + env.action_space.shape, dtype=np.float32))
        env.close()
    except Exception:  # noqa: BLE001 - warming is an optimisation; the training reports errors
        pass


def exit_description(code: int | None) -> str:
    """A worker's exit code in words ("killed by signal SIGKILL", "exited with code 3")."""
    if code is None:
        return "still running"
    if code < 0:
        try:
            return f"killed by signal {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exited with code {code}"


@dataclass
class Running:
    """A started worker: its task, process, result file, start time (``perf_counter``, s) and
    worker slot."""

    task: TrainTask
    proc: Any
    result_file: Path
    started: float
    slot: int = -1


def start_process(p: Any, tries: int = 3) -> None:
    """``p.start()``, retried when the forkserver died under it (BrokenPipeError / EOFError:
    multiprocessing starts a new forkserver on the next try)."""
    for k in range(tries):
        try:
            p.start()
            return
        except (BrokenPipeError, ConnectionError, EOFError):
            if k == tries - 1:
                raise
            time.sleep(0.2)


def kill_process(proc: Any) -> None:
    """Stop a worker process: SIGTERM, then SIGKILL when it is still alive after 5 s."""
    proc.terminate()
    proc.join(5)
    if proc.is_alive():
        proc.kill()
        proc.join(5)


def collect_result(r: Running, timed_out: bool, timeout_s: float | None) -> TrainResult:
    """The result of a finished (joined) worker: its result file, or a failure saying why
    there is none (wall-clock timeout, oversized or unreadable file, a reward call killed by
    SIGVTALRM, or the exit code)."""
    wall = round(time.perf_counter() - r.started, 3)
    if timed_out:
        res = TrainResult.failed("timeout", f"training ran past its {timeout_s} s wall-clock limit",
                                 **result_meta(r.task))
        res.failure["limit"] = WALL_CLOCK_LIMIT
    elif r.result_file.is_file() and r.result_file.stat().st_size > MAX_RESULT_BYTES:
        res = TrainResult.failed("crash", f"the worker's result file is larger than "
                                 f"{MAX_RESULT_BYTES} bytes", **result_meta(r.task))
    elif r.result_file.is_file():
        try:
            res = TrainResult.from_dict(json.loads(r.result_file.read_text()))
        except (OSError, ValueError, TypeError, KeyError, RecursionError) as e:
            res = TrainResult.failed("crash", f"unreadable worker result: {str(e)[:200]}",
                                     **result_meta(r.task))
    elif r.proc.exitcode == -signal.SIGVTALRM:
        res = TrainResult.failed("timeout", "a single reward call ran past its limit inside one C "
                                 "routine; the training process was terminated",
                                 **result_meta(r.task))
    else:
        res = TrainResult.failed("crash", f"training worker {exit_description(r.proc.exitcode)}",
                                 **result_meta(r.task))
    if not res.ok and res.failure is not None and res.failure.get("kind") in ("crash", "timeout"):
        res.wall_s = res.wall_s or wall
    res.extra["parent_wall_s"] = wall
    return res


__all__ = ["MAX_RESULT_BYTES", "child_main", "warm_simulator", "exit_description", "Running",
           "start_process", "kill_process", "collect_result"]
