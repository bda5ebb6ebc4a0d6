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
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import os
import re
import signal
import time
import traceback
from dataclasses import asdict, dataclass, field
from multiprocessing.connection import wait as mp_wait
from pathlib import Path
from typing import Any, Callable, Literal, Mapping, Sequence

from evonav import progress
from evonav.rl.train import EnvFactory, TrainResult, as_reward_spec, train_candidate

#: Modules the forkserver imports once, before it forks training workers. ``torch._dynamo``
#: (imported lazily by the first optimizer) and the simulator (whose numba functions need a
#: writable cache folder when they are decorated) are loaded here, unconfined, because a
#: confined worker can write neither bytecode nor numba caches.
FORKSERVER_PRELOAD = ("torch", "torch._dynamo", "stable_baselines3", "sb3_contrib",
                      "evonav.rl.train", "evonav.rl.policies", "evonav.sim.env")

#: Largest result file the parent reads from a worker (the worker is not trusted), bytes.
MAX_RESULT_BYTES = 16 << 20

#: Values of ``TrainTask.device``.
DEVICES = ("cpu", "cuda", "auto")

_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,127}$")


@dataclass(frozen=True)
class TrainTask:
    """One training to run: the arguments of :func:`~evonav.rl.train.train_candidate`.

    Attributes:
        task_id: unique, file-name safe id (letters, digits, ``_ . -``); names the checkpoint.
        reward: reward spec (RewardSpec fields as a dict, or a builtin name).
        algo, policy: preset names or dicts of config fields.
        sim: SimConfig fields (dict) or None for defaults.
        steps, seed: env-steps and training seed.
        outdir: run folder of this training.
        options: extra keyword arguments of ``train_candidate`` (``log_formats``, ``device``,
            ``save_model``, ``curve_rows``).
        device: torch device of the training, "cpu" | "cuda" | "auto" (an explicit
            ``options["device"]`` wins). On the Ray backend with GPUs, "cpu" becomes "auto".
        flat_obs: train on flat observations (:mod:`evonav.rl.flatobs`; speed only).
        bf16: bf16 autocast of the attention extractor (:mod:`evonav.rl.precision`; changes
            the numbers: part of the fingerprint when true).
    """

    task_id: str
    reward: Mapping[str, Any] | str
    algo: str | Mapping[str, Any]
    policy: str | Mapping[str, Any]
    sim: Mapping[str, Any] | None
    steps: int
    seed: int
    outdir: str
    options: Mapping[str, Any] = field(default_factory=dict)
    device: str = "cpu"
    flat_obs: bool = False
    bf16: bool = False

    def __post_init__(self) -> None:
        for k in ("flat_obs", "bf16"):
            if not isinstance(getattr(self, k), bool):
                raise ValueError(f"TrainTask.{k} must be true or false, got {getattr(self, k)!r}")
        if self.device not in DEVICES:
            raise ValueError(f"TrainTask.device must be one of {DEVICES}, got {self.device!r}")
        if not isinstance(self.task_id, str) or not _ID_RE.match(self.task_id):
            raise ValueError(f"task_id must be file-name safe (letters, digits, _ . -), got "
                             f"{self.task_id!r}")
        allowed = {"log_formats", "device", "save_model", "curve_rows"}
        bad = set(self.options) - allowed
        if bad:
            raise ValueError(f"TrainTask.options has unknown keys {sorted(bad)}; allowed {sorted(allowed)}")
        as_reward_spec(self.reward)  # validates early, in the parent

    def train_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for ``train_candidate`` beyond the positional ones."""
        flags = {k: True for k in ("flat_obs", "bf16") if getattr(self, k)}
        return {"device": self.device, **flags, **dict(self.options)}

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        if not isinstance(self.reward, str):
            d["reward"] = as_reward_spec(self.reward).to_dict()
        return d

    def fingerprint(self) -> str:
        """SHA-256 of the task's full content (a changed task never reuses an old checkpoint).
        The default device ("cpu"), ``flat_obs`` false and ``bf16`` false are left out, so
        checkpoints from before those fields still match."""
        d = self.to_dict()
        if d.get("device") == "cpu":
            d.pop("device")
        for k in ("flat_obs", "bf16"):
            if not d.get(k):
                d.pop(k, None)
        blob = json.dumps(d, sort_keys=True, default=repr)
        return hashlib.sha256(blob.encode()).hexdigest()


def _result_meta(task: TrainTask) -> dict[str, Any]:
    spec = as_reward_spec(task.reward)
    pol = task.policy if isinstance(task.policy, str) else str(task.policy.get("name", "?"))
    algo = task.algo if isinstance(task.algo, str) else str(task.algo.get("algo", task.algo.get("preset", "?")))
    return dict(reward=spec.name, reward_kind=spec.kind, algo=algo, policy=pol, seed=int(task.seed),
                outdir=task.outdir)


# ------------------------------------------------------------------------------ checkpoints

#: Failure kinds of the machinery, not of the reward: the worker died or its result was unreadable
#: ("crash"), or the worker itself failed with a builtin reward / its confinement was refused
#: ("internal"). Together with the training's wall-clock "timeout" (machine load decides it, and
#: ``timeout_s`` is no part of a task's fingerprint) they are worth retrying, see
#: :func:`infrastructure_failure`.
INFRA_KINDS = ("crash", "internal")

#: ``failure["limit"]`` of a training killed at its wall-clock limit (``timeout_s``).
WALL_CLOCK_LIMIT = "training_wall_clock"


def infrastructure_failure(failure: Mapping[str, Any] | None) -> bool:
    """Whether a failed training's ``failure`` dict says the infrastructure failed (retry it),
    rather than the candidate (deterministic: its code raised, returned a wrong type or NaN, ran
    one reward call past its budget, or the training ran out of its memory allowance, which
    the task's limits fix). True for :data:`INFRA_KINDS` and for the wall-clock ``"timeout"``
    of the whole training; False for None and every other kind."""
    if not failure:
        return False
    kind = failure.get("kind")
    if kind in INFRA_KINDS:
        return True
    return kind == "timeout" and (failure.get("limit") == WALL_CLOCK_LIMIT
                                  or str(failure.get("message", "")).startswith(
                                      "training ran past its"))  # records before the marker



def checkpoint_path(checkpoint_dir: str | os.PathLike, task: TrainTask) -> Path:
    return Path(checkpoint_dir) / f"{task.task_id}.json"


def load_checkpoint(checkpoint_dir: str | os.PathLike, task: TrainTask, *,
                    retry_failed: Callable[[Mapping[str, Any]], bool] | None = None
                    ) -> TrainResult | None:
    """The stored result of ``task`` if its checkpoint exists and matches the task, else None.
    A corrupt checkpoint file is ignored (the task runs again and overwrites it), and so is a
    stored failure for which ``retry_failed(failure)`` is true (e.g.
    :func:`infrastructure_failure`)."""
    p = checkpoint_path(checkpoint_dir, task)
    if not p.is_file():
        return None
    try:
        d = json.loads(p.read_text())
        if d.get("fingerprint") != task.fingerprint():
            return None
        res = TrainResult.from_dict(d["result"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if not res.ok and retry_failed is not None and retry_failed(res.failure or {}):
        return None
    return res


def save_checkpoint(checkpoint_dir: str | os.PathLike, task: TrainTask, result: TrainResult) -> Path:
    from evonav.runrecord import write_json

    p = checkpoint_path(checkpoint_dir, task)
    write_json(p, {"task_id": task.task_id, "fingerprint": task.fingerprint(),
                   "task": task.to_dict(), "result": result.to_dict()})
    return p


# ----------------------------------------------------------------------------- worker side


def _child_main(task: TrainTask, result_file: str, limits: Any, torch_threads: int | None,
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
            _warm_simulator(task)
        rdir = os.path.dirname(result_file)
        os.environ["TMPDIR"] = rdir  # scratch of third-party code lands in a writable folder
        conf = confine_training(limits, outdir=task.outdir, write_dirs=[rdir], device=device,
                                uid=uid)
    except BaseException as e:  # noqa: BLE001 - strict mode refusal or a broken system
        res = TrainResult.failed("internal", f"confinement failed: {type(e).__name__}: {e}",
                                 **_result_meta(task))
    else:
        try:
            res = train_candidate(task.reward, task.algo, task.policy, task.sim, task.steps,
                                  task.seed, task.outdir, torch_threads=torch_threads,
                                  env_factory=env_factory, **task.train_kwargs())
        except MemoryError:
            res = TrainResult.failed("memory", "the training ran out of its memory allowance",
                                     **_result_meta(task))
        except BaseException as e:  # noqa: BLE001 - the worker reports everything
            kind = "exception" if as_reward_spec(task.reward).kind == "candidate" else "internal"
            res = TrainResult.failed(kind, f"{type(e).__name__}: {str(e)[:500]}",
                                     **_result_meta(task))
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


def _warm_simulator(task: TrainTask) -> None:
    """Import every simulator module with numba kernels and run the vec env once before
    confinement (JIT-compiled or loaded from the cache, which a confined process could not
    write), with the builtin reward. Kernels this misses (rare branches, other type
    specialisations) compile in memory inside the worker: its cache saves are best-effort
    (:mod:`evonav.rl.jitcache`)."""
    try:
        import importlib

        import numpy as np

        for mod in ("orca", "policies", "rewards", "scenarios", "world"):  # every @njit module
            importlib.import_module(f"evonav.sim.{mod}")

        from evonav.rl.envs import resolve_sim_config
        from evonav.sim.env import CrowdNavVecEnv

        env = CrowdNavVecEnv(1, resolve_sim_config(task.sim), reward="crowdnav", seed=0)
        env.reset()
        env.step(np.zeros((1,) + env.action_space.shape, dtype=np.float32))
        env.close()
    except Exception:  # noqa: BLE001 - warming is an optimisation; the training reports errors
        pass


def _exit_description(code: int | None) -> str:
    if code is None:
        return "still running"
    if code < 0:
        try:
            return f"killed by signal {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exited with code {code}"


def run_isolated(task: TrainTask, *, limits: Any = None, torch_threads: int | None = 1,
                 env_factory: EnvFactory | None = None, timeout_s: float | None = None,
                 start_method: str = "forkserver") -> TrainResult:
    """Run one task in a fresh worker process and wait for it (used by the Ray backend)."""
    out = run_trainings([task], max_workers=1, limits=limits, torch_threads=torch_threads,
                        env_factory=env_factory, timeout_s=timeout_s, start_method=start_method)
    return out[task.task_id]


# ----------------------------------------------------------------------------- parent side


@dataclass
class _Running:
    task: TrainTask
    proc: Any
    result_file: Path
    started: float
    slot: int = -1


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


def _run_local(todo: list[TrainTask], finish: Callable[[TrainTask, TrainResult], None], *,
               max_workers: int, limits: Any, torch_threads: int | None,
               env_factory: EnvFactory | None, timeout_s: float | None, start_method: str) -> None:
    import tempfile

    from evonav.rewards.confine import acquire_slot, check_requirement, release_slot, slot_uid

    lim = _limits_or_default(limits)
    check_requirement(lim.require, lim.uid_base)  # strict: refuse here, once, clearly
    ctx = mp.get_context(start_method)
    if start_method == "forkserver":
        # Workers fork from a server that has already imported torch / SB3 (seconds per worker
        # saved); no torch thread pool exists yet at that point, so forking is safe.
        ctx.set_forkserver_preload(list(FORKSERVER_PRELOAD))
    pending = list(todo)
    running: list[_Running] = []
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
                    p = ctx.Process(target=_child_main, name=f"evonav-train-{task.task_id}",
                                    args=(task, str(rf), lim, torch_threads, env_factory, uid))
                    try:
                        _start(p)
                    except Exception as e:  # noqa: BLE001 - e.g. BrokenPipeError: a dead forkserver
                        release_slot(slot)
                        finish(task, TrainResult.failed(
                            "crash", f"could not start the training worker: {type(e).__name__}: "
                            f"{e}", **_result_meta(task)))
                        continue
                    running.append(_Running(task, p, rf, time.perf_counter(), slot))
                if not running:
                    continue
                wait_for = 1.0
                if timeout_s is not None:
                    now = time.perf_counter()
                    wait_for = max(0.01, min(wait_for, min(r.started + timeout_s - now
                                                           for r in running)))
                mp_wait([r.proc.sentinel for r in running], timeout=wait_for)
                still: list[_Running] = []
                for r in running:
                    timed_out = (timeout_s is not None and r.proc.is_alive()
                                 and time.perf_counter() - r.started > timeout_s)
                    if timed_out:
                        _kill(r.proc)
                    if r.proc.is_alive():
                        still.append(r)
                        continue
                    r.proc.join()
                    release_slot(r.slot)
                    try:
                        res = _collect(r, timed_out, timeout_s)
                    except Exception as e:  # noqa: BLE001 - whatever a worker left behind
                        res = TrainResult.failed("crash", f"unreadable worker result: {e}",
                                                 **_result_meta(r.task))
                    finish(r.task, res)
                running = still
        except BaseException:
            for r in running:  # interrupted: stop our own workers, keep finished checkpoints
                _kill(r.proc)
                release_slot(r.slot)
            raise


def _limits_or_default(limits: Any) -> Any:
    """``limits`` as a ``SandboxLimits`` (None: the defaults; there is no unconfined path)."""
    from evonav.rewards.sandbox import SandboxLimits

    if limits is None:
        return SandboxLimits()
    if isinstance(limits, SandboxLimits):
        return limits
    return SandboxLimits(**dict(limits))


def _start(p: Any, tries: int = 3) -> None:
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


def _kill(proc: Any) -> None:
    proc.terminate()
    proc.join(5)
    if proc.is_alive():
        proc.kill()
        proc.join(5)


def _collect(r: _Running, timed_out: bool, timeout_s: float | None) -> TrainResult:
    wall = round(time.perf_counter() - r.started, 3)
    if timed_out:
        res = TrainResult.failed("timeout", f"training ran past its {timeout_s} s wall-clock limit",
                                 **_result_meta(r.task))
        res.failure["limit"] = WALL_CLOCK_LIMIT
    elif r.result_file.is_file() and r.result_file.stat().st_size > MAX_RESULT_BYTES:
        res = TrainResult.failed("crash", f"the worker's result file is larger than "
                                 f"{MAX_RESULT_BYTES} bytes", **_result_meta(r.task))
    elif r.result_file.is_file():
        try:
            res = TrainResult.from_dict(json.loads(r.result_file.read_text()))
        except (OSError, ValueError, TypeError, KeyError, RecursionError) as e:
            res = TrainResult.failed("crash", f"unreadable worker result: {str(e)[:200]}",
                                     **_result_meta(r.task))
    elif r.proc.exitcode == -signal.SIGVTALRM:
        res = TrainResult.failed("timeout", "a single reward call ran past its limit inside one C "
                                 "routine; the training process was terminated",
                                 **_result_meta(r.task))
    else:
        res = TrainResult.failed("crash", f"training worker {_exit_description(r.proc.exitcode)}",
                                 **_result_meta(r.task))
    if not res.ok and res.failure is not None and res.failure.get("kind") in ("crash", "timeout"):
        res.wall_s = res.wall_s or wall
    res.extra["parent_wall_s"] = wall
    return res


# -------------------------------------------------------------------------------------- Ray


def ray_available() -> bool:
    """True when the optional ``ray`` package can be imported."""
    import importlib.util

    return importlib.util.find_spec("ray") is not None


def _run_ray(todo: list[TrainTask], finish: Callable[[TrainTask, TrainResult], None], *,
             limits: Any, torch_threads: int | None, env_factory: EnvFactory | None,
             timeout_s: float | None, start_method: str, address: str | None, num_cpus: float,
             num_gpus: float | None) -> None:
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
        remote = ray.remote(num_cpus=num_cpus, num_gpus=num_gpus, max_retries=0)(_ray_entry)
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
                                         **_result_meta(task))
            finish(task, res)
    finally:
        if started_here:
            ray.shutdown()


def _ray_entry(task: TrainTask, limits: Any, torch_threads: int | None,
               env_factory: EnvFactory | None, timeout_s: float | None,
               start_method: str) -> dict[str, Any]:
    return run_isolated(task, limits=limits, torch_threads=torch_threads,
                        env_factory=env_factory, timeout_s=timeout_s,
                        start_method=start_method).to_dict()


__all__ = [
    "TrainTask", "run_trainings", "run_isolated", "load_checkpoint", "save_checkpoint",
    "infrastructure_failure", "INFRA_KINDS",
    "checkpoint_path", "ray_available",
]
