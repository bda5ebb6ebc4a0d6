"""The isolated training worker of :mod:`evonav.rl.workers`: the body of the fresh process one
training runs in, and the parent's handling of that process.

:func:`child_main` runs in the worker: a clean start (:mod:`evonav.rl.worker_start`: new
session, stdio to a log, inherited descriptors closed), its own scratch tmpfs, the simulator
warmed (:func:`warm_simulator`, numba kernels compiled or loaded before confinement), the
confinement (:func:`evonav.rl.confinement.confine_training`), then the ``confined`` frame, the
training and the ``result`` frame on the host's channel (:mod:`evonav.rl.channel`). It never
raises. In the parent, :func:`start_process` / :func:`kill_process` start and stop it,
:func:`watch` reads its channel, measures it from outside once it is confined and ends it
:data:`RESULT_GRACE_S` after its result, and :func:`collect_result` turns what it sent (or only
an exit code) into a result with the host's fields re-derived (:func:`rederive`): a failure of
kind ``"timeout"`` (wall clock), ``"crash"`` (died without a result) or a typed reward-call
timeout (SIGVTALRM). No file the worker could write is read as its result.
"""

from __future__ import annotations

import os
import signal
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from evonav.rl.tasks import WALL_CLOCK_LIMIT, TrainTask, result_meta
from evonav.rl.train import EnvFactory, TrainResult, as_reward_spec, train_candidate

#: Largest result the parent reads from a worker (the worker is not trusted), bytes.
MAX_RESULT_BYTES = 16 << 20
#: Largest model file a worker's success may name (its file-size cap).
MODEL_MAX_BYTES = 2 << 30
#: Size (MiB) and inode caps of a training worker's private scratch tmpfs (``TMPDIR``).
SCRATCH_MB, SCRATCH_INODES = 512.0, 8192


def child_main(task: TrainTask, result_file: str, limits: Any, torch_threads: int | None,
               env_factory: EnvFactory | None, uid: int | None = None,
               channel: Any = None) -> None:
    """Body of a worker process: a clean start (:func:`evonav.rl.worker_start.clean_start`),
    confinement (before the candidate's source is even loaded), the ``confined`` frame, the
    training, the ``result`` frame on the host's ``channel``. ``result_file`` names the worker's
    private folder (its log goes there; nothing the host trusts does). Never raises."""
    t0, c0 = time.perf_counter(), time.process_time()
    conf: dict[str, Any] | None = None
    rdir = os.path.dirname(result_file)
    fd = channel.fileno() if channel is not None else -1
    try:
        from evonav.rl.worker_start import clean_start

        clean_start(fd, os.path.join(rdir, "worker.log"))
        from evonav.rewards.oskernel import private_scratch
        from evonav.rl.confinement import confine_training
        from evonav.rl.model import resolve_device

        scratch = os.path.join(rdir, "scratch")  # its own tmpfs (size and inode caps)
        fs = private_scratch(scratch, SCRATCH_MB, SCRATCH_INODES)
        device = resolve_device(str(task.train_kwargs().get("device", "cpu")))
        if env_factory is None:
            warm_simulator(task)
        os.environ["TMPDIR"] = scratch  # scratch of third-party code lands in a writable folder
        conf = confine_training(limits, outdir=task.outdir, write_dirs=[scratch], device=device,
                                uid=uid)
        conf["scratch"] = fs
        _send(fd, {"frame": "confined", "report": conf, "pid": os.getpid()})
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
        from evonav.rl.jitcache import skipped_saves

        res.extra["jit_cache_skipped"] = skipped_saves()  # compiled in memory, file not written
    res.extra["worker_wall_s"] = round(time.perf_counter() - t0, 3)
    res.extra["worker_cpu_s"] = round(time.process_time() - c0, 3)
    res.extra["worker_pid"] = os.getpid()
    try:
        _send(fd, {"frame": "result", "result": res.to_dict()})
    except BaseException:  # pragma: no cover - parent reports the missing result as a crash
        os._exit(3)


def _send(fd: int, obj: dict[str, Any]) -> None:
    from evonav.rl.channel import send_frame

    if fd >= 0:
        send_frame(fd, obj)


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
    """A started worker: its task, process, private folder's result path (the folder only),
    start time (``perf_counter``, s), worker slot, the host's end of its channel, what the host
    measured of it once it was confined (:func:`evonav.rewards.procinfo.measure`), when its
    result arrived and its CPU seconds then (``/proc/<pid>/stat``), and the slot's uid."""

    task: TrainTask
    proc: Any
    result_file: Path
    started: float
    slot: int = -1
    reader: Any = None
    measured: dict[str, Any] | None = None
    result_at: float | None = None
    host_cpu_s: float | None = None
    uid: int | None = None
    ended_by_host: bool = False


#: Seconds a worker may live on after its result arrived (a lingering non-daemon thread, a slow
#: exit); then the host ends its process group. Its result is already in.
RESULT_GRACE_S = 2.0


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


def kill_process(proc: Any, grace_s: float = 5.0) -> None:
    """Stop a worker process: SIGTERM, then SIGKILL to its process group (its own session,
    :func:`evonav.rl.worker_start.clean_start`) when it is still alive after ``grace_s``."""
    if grace_s > 0:
        proc.terminate()
        proc.join(grace_s)
    if proc.is_alive():
        pid = proc.pid
        try:
            if pid and os.getpgid(pid) == pid:  # its own group, never the forkserver's
                os.killpg(pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        proc.kill()
        proc.join(5)


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU seconds of process ``pid`` from ``/proc/<pid>/stat`` (None: gone)."""
    try:
        with open(f"/proc/{int(pid)}/stat", "rb") as f:
            fields = f.read().rsplit(b")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def watch(r: Running, now: float) -> None:
    """Read what the worker sent (never blocks); measure it from outside once it is confined;
    end it :data:`RESULT_GRACE_S` after its result (or at once when its channel is broken)."""
    from evonav.rewards.procinfo import measure

    r.reader.pump()
    if r.measured is None and r.reader.first("confined") is not None:
        r.measured = measure(r.proc.pid, expect_uid=r.uid)
    if r.result_at is None and r.reader.first("result") is not None:
        r.result_at = now
        r.host_cpu_s = cpu_seconds(r.proc.pid)
    late = r.result_at is not None and now - r.result_at > RESULT_GRACE_S
    if (late or r.reader.error) and r.proc.is_alive():
        r.ended_by_host = True
        kill_process(r.proc, grace_s=0.0)


def collect_result(r: Running, timed_out: bool, timeout_s: float | None) -> TrainResult:
    """The result of a finished (joined) worker, from the host's own channel only (never a file
    the worker could write), with every field the host relies on re-derived
    (:func:`rederive`); or a failure saying why there is none (wall-clock timeout, a broken
    channel, a reward call killed by SIGVTALRM, or the exit code)."""
    wall = round(time.perf_counter() - r.started, 3)
    frame = None
    if r.reader is not None:
        r.reader.pump()
        frame = r.reader.first("result")
    if frame is not None and isinstance(frame.get("result"), dict):
        try:
            res = rederive(TrainResult.from_dict(frame["result"]), r)
        except (ValueError, TypeError, KeyError, RecursionError) as e:
            res = TrainResult.failed("crash", f"unreadable worker result: {str(e)[:200]}",
                                     **result_meta(r.task))
    elif timed_out:
        res = TrainResult.failed("timeout", f"training ran past its {timeout_s} s wall-clock limit",
                                 **result_meta(r.task))
        res.failure["limit"] = WALL_CLOCK_LIMIT
    elif r.reader is not None and (r.reader.error or frame is not None):
        # after the confined frame, candidate code may have garbled the channel: its failure
        ran = (r.reader.first("confined") is not None
               and as_reward_spec(r.task.reward).kind == "candidate")
        res = TrainResult.failed("exception" if ran else "crash", f"unreadable worker result: "
                                 f"{r.reader.error or 'not a result'}", **result_meta(r.task))
    elif r.proc.exitcode == -signal.SIGVTALRM:
        res = TrainResult.failed("timeout", "a single reward call ran past its limit inside one C "
                                 "routine; the training process was terminated",
                                 **result_meta(r.task))
    else:
        res = TrainResult.failed("crash", f"training worker {exit_description(r.proc.exitcode)} "
                                 "without a result", **result_meta(r.task))
    if not res.ok and res.failure is not None and res.failure.get("kind") in ("crash", "timeout"):
        res.wall_s = res.wall_s or wall
    res.extra["parent_wall_s"] = wall
    from evonav.rewards.confine import LAYERS
    from evonav.rewards.procinfo import protections

    before = r.reader.first("confined") if r.reader is not None else None
    res.extra["process_limits"] = None
    if before is not None:
        rep = before.get("report") if isinstance(before.get("report"), dict) else {}
        res.extra["process_limits"] = protections(r.measured, rep, LAYERS)
        res.extra["process_limits"]["scratch"] = rep.get("scratch")
    if r.ended_by_host and r.result_at is not None:
        res.extra["ended_by_host_after_result_s"] = RESULT_GRACE_S
    return res


def rederive(res: TrainResult, r: Running) -> TrainResult:
    """Overwrite what a worker's result may not decide: the task's own fields (reward, algo,
    policy, seed, run folder), the model (only ``<outdir>/model.zip``, a regular file, never a
    link; a success without it is a ``crash``), times at most what the host measured, and a
    reported failure that would count as the infrastructure's (retried on every call) is the
    candidate's once candidate code could have run."""
    from evonav.rl.tasks import infrastructure_failure
    from evonav.untrusted import open_under

    task = r.task
    for k, v in result_meta(task).items():
        setattr(res, k, v)
    res.ok = bool(res.ok is True)
    res.model_path = None
    if res.ok and task.train_kwargs().get("save_model", True):
        try:
            os.close(open_under(task.outdir, "model.zip", MODEL_MAX_BYTES))
        except OSError as e:
            return TrainResult.failed("crash", f"the worker reported success but its model "
                                      f"file was refused: {e}", **result_meta(task))
        res.model_path = str(Path(task.outdir) / "model.zip")
    if res.ok:
        res.failure = None
    elif not isinstance(res.failure, dict):
        res.failure = {"kind": "exception", "message": "the worker reported a failure",
                       "env_steps": 0}
    elif (as_reward_spec(task.reward).kind == "candidate" and r.reader.first("confined")
          and infrastructure_failure(res.failure)):
        res.failure = {"kind": "exception", "env_steps": 0,
                       "message": f"the worker reported: {str(res.failure.get('message'))[:300]}"}
    wall = time.perf_counter() - r.started
    res.wall_s = min(_num(res.wall_s), round(wall, 3))
    if r.host_cpu_s is not None:
        res.cpu_s = min(_num(res.cpu_s), round(r.host_cpu_s, 3))
        res.extra["host_cpu_s"] = round(r.host_cpu_s, 3)
    res.gpu_s = min(_num(res.gpu_s), res.wall_s)
    res.env_steps = int(max(0, _num(res.env_steps)))
    res.device = str(res.device)[:32]
    res.extra = res.extra if isinstance(res.extra, dict) else {}
    res.curve = _clean_rows(res.curve)
    if isinstance(res.failure, dict):
        res.failure["kind"] = str(res.failure.get("kind"))[:40]
    return res


def _clean_rows(rows: Any) -> list[dict[str, Any]]:
    """Learning-curve rows as the host's code expects them: dicts of str -> number (anything
    else dropped); the values themselves are kept as sent (they are the candidate's own
    training's, see docs/security.md)."""
    if not isinstance(rows, list):
        return []
    return [{str(k): v for k, v in row.items() if v is None or isinstance(v, (int, float))}
            for row in rows if isinstance(row, dict)]


def _num(v: Any) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return 0.0
    return f if f == f and abs(f) < 1e18 else 0.0


__all__ = ["MAX_RESULT_BYTES", "RESULT_GRACE_S", "child_main", "warm_simulator",
           "exit_description", "Running", "start_process", "kill_process", "collect_result",
           "rederive", "watch", "cpu_seconds"]
