"""The Stage I scoring pool: :class:`SandboxPool` runs every candidate in a fresh confined child
of one of its worker processes (:mod:`evonav.rewards.worker_proc`) on an episode batch and
returns an :class:`EvalResult`; :func:`smoke_test` runs a candidate on a few synthetic states in
a one-worker pool. A failing candidate is a result, never an exception; a worker that dies or
overruns is killed and replaced and the pool keeps going (layers: :mod:`evonav.rewards.sandbox`).
"""

from __future__ import annotations

import queue
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np

from evonav.rewards.confine import check_requirement
from evonav.rewards.episodes import EpisodeBatch, is_record
from evonav.rewards.errors import CandidateError
from evonav.rewards.loader import Candidate, load_candidate
from evonav.rewards.sandbox_limits import SandboxLimits
from evonav.rewards.worker_proc import WorkerDead, WorkerDeadline, WorkerProc

if TYPE_CHECKING:
    from evonav.sim.record import EpisodeRecord


@dataclass
class EvalResult:
    """Outcome of evaluating one candidate on an episode batch.

    Attributes:
        rewards: per episode, the per-step rewards, shape (T_i,), for steps 1..T_i; None when the
            candidate failed.
        error: the failure, or None.
        calls: reward calls made (up to the failure).
        seconds: wall-clock seconds of the evaluation as measured by the worker (or the parent
            when the worker died / was killed).
    """

    rewards: list[np.ndarray] | None
    error: CandidateError | None
    calls: int
    seconds: float

    @property
    def ok(self) -> bool:
        return self.error is None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (rewards as lists)."""
        return {
            "ok": self.ok,
            "error": self.error.to_dict() if self.error else None,
            "calls": self.calls, "seconds": self.seconds,
            "rewards": [r.tolist() for r in self.rewards] if self.rewards is not None else None,
        }


def _load(text: str) -> Candidate | CandidateError:
    """:func:`load_candidate`, with anything the candidate's text makes the checks raise as a
    typed failure (never an exception of the host)."""
    try:
        return load_candidate(text)
    except CandidateError as e:
        return e
    except (SystemError, RecursionError, MemoryError, ValueError) as e:
        return CandidateError("syntax", f"source cannot be checked: {type(e).__name__}: "
                              f"{str(e)[:200]}")


def _as_batch(episodes: "Sequence[EpisodeRecord] | EpisodeBatch | EpisodeRecord") -> EpisodeBatch:
    if isinstance(episodes, EpisodeBatch):
        return episodes
    if is_record(episodes):
        return EpisodeBatch.from_records([episodes])
    if not isinstance(episodes, Sequence):
        raise TypeError(f"episodes must be an EpisodeBatch or a sequence of EpisodeRecord, got "
                        f"{type(episodes).__name__}")
    return EpisodeBatch.from_records(episodes)


class SandboxPool:
    """A pool of confined worker processes that evaluate candidates on episode batches.

    Args:
        workers: number of worker processes (each runs one evaluation at a time).
        limits: resource limits (defaults: :class:`SandboxLimits`).
        worker_config: extra settings for the workers (tests only, e.g. ``probe_file``).

    The pool is a context manager; :meth:`close` stops the workers. It is thread-safe:
    :meth:`evaluate` may be called from several threads (each call takes an idle worker).
    Workers are reused across candidates and keep the last two episode batches they received.
    """

    def __init__(self, workers: int = 2, limits: SandboxLimits | None = None, *,
                 worker_config: Mapping[str, Any] | None = None) -> None:
        if not isinstance(workers, int) or workers < 1:
            raise ValueError(f"workers must be a positive int, got {workers!r}")
        self.limits = limits or SandboxLimits()
        self.support = check_requirement(self.limits.require, self.limits.uid_base)
        self._extra = dict(worker_config or {})
        self._workers: list[WorkerProc | None] = [self._spawn() for _ in range(workers)]
        self._idle: queue.Queue[int] = queue.Queue()
        for i in range(workers):
            self._idle.put(i)
        self._lock = threading.Lock()
        self._closed = False
        self.workers_started = workers
        self.workers_replaced = 0

    # -------------------------------------------------------------- lifecycle
    def _spawn(self) -> WorkerProc:
        return WorkerProc(self.limits, self._extra)

    def __enter__(self) -> "SandboxPool":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        """Stop all workers (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            ws, self._workers = self._workers, []
        for w in ws:
            if w is not None:
                w.close()

    def __del__(self) -> None:  # pragma: no cover - safety net
        try:
            self.close()
        except Exception:
            pass

    @property
    def size(self) -> int:
        return len(self._workers)

    def worker_pids(self) -> list[int]:
        """Process ids of the current workers (for tests and monitoring)."""
        return [w.pid for w in self._workers if w is not None]

    def _replace(self, i: int) -> WorkerProc:
        old = self._workers[i]
        if old is not None:
            old.kill()
        w = self._spawn()
        self._workers[i] = w
        self.workers_replaced += 1
        return w

    # -------------------------------------------------------------- evaluation
    def evaluate(self, cand: Candidate | str, episodes: "Sequence[EpisodeRecord] | EpisodeBatch",
                 budget_s: float | None = None) -> EvalResult:
        """Evaluate one candidate on every step of every episode.

        Args:
            cand: a :class:`Candidate` (or raw text, loaded with :func:`load_candidate` first).
            episodes: an :class:`EpisodeBatch` (reuse it across candidates) or EpisodeRecords.
            budget_s: wall-clock budget for this evaluation (default ``limits.eval_timeout_s``).

        Returns:
            An :class:`EvalResult`; a failure of the candidate is a result, never an exception.

        Raises:
            ValueError / TypeError: bad ``episodes`` or ``budget_s`` (the caller's mistake).
            RuntimeError: the pool is closed.
        """
        batch = _as_batch(episodes)
        lim = self.limits.for_eval(budget_s)
        if isinstance(cand, str):
            loaded = _load(cand)
            if isinstance(loaded, CandidateError):
                return EvalResult(None, loaded, 0, 0.0)
            cand = loaded
        if not isinstance(cand, Candidate):
            raise TypeError(f"cand must be a Candidate, got {type(cand).__name__}")
        msg = {"cmd": "eval", "key": batch.key, "source": cand.source,
               "func_name": cand.func_name, "limits": lim}
        return self._run(msg, lim, batch=batch, expected=batch.total_steps)

    def evaluate_many(self, cands: Sequence[Candidate | str],
                      episodes: "Sequence[EpisodeRecord] | EpisodeBatch",
                      budget_s: float | None = None) -> list[EvalResult]:
        """Evaluate several candidates in parallel over the workers; results in input order."""
        batch = _as_batch(episodes)
        if not cands:
            return []
        with ThreadPoolExecutor(max_workers=min(self.size, len(cands))) as ex:
            return list(ex.map(lambda c: self.evaluate(c, batch, budget_s), cands))

    def smoke_test(self, cand: Candidate | str, n: int | None = None, seed: int = 0
                   ) -> CandidateError | None:
        """Run the candidate on ``n`` synthetic states (:func:`sample_states`, edge cases
        included); the first failure, or None."""
        from evonav.rewards.samples import sample_state_kwargs

        if isinstance(cand, str):
            loaded = _load(cand)
            if isinstance(loaded, CandidateError):
                return loaded
            cand = loaded
        n = n or self.limits.smoke_states
        lim = self.limits.for_eval(None)
        states = sample_state_kwargs(n, seed)
        msg = {"cmd": "states", "states": states, "source": cand.source,
               "func_name": cand.func_name, "limits": lim}
        return self._run(msg, lim, batch=None, expected=n).error

    def probe(self, **kw: Any) -> dict[str, str]:
        """Run the worker's fixed escape attempts (real ``os`` calls) and report which were
        blocked; see :func:`evonav.rewards._worker.probe`. For tests and audits."""
        i = self._idle.get()
        try:
            w = self._worker(i)
            w.ensure_ready()
            w.send({"cmd": "probe", "limits": {"call_timeout_s": 60.0, "eval_timeout_s": 60.0},
                    **kw})
            header, _ = w.recv(time.monotonic() + 90.0, 0)
            if isinstance(header.get("confinement"), dict):
                w.limit_report = header["confinement"]
            if "probe" not in header:
                raise RuntimeError(f"probe failed: {str(header)[:500]}")
            return dict(header["probe"])
        finally:
            self._idle.put(i)

    def limit_reports(self) -> list[dict[str, Any] | None]:
        """Per worker, what its latest candidate process reported about its confinement
        (:class:`~evonav.rewards.confine.ConfineReport` as a dict; None before the first)."""
        return [w.limit_report if w else None for w in self._workers]

    def protections(self) -> dict[str, Any]:
        """For ``run.json``: ``require``, what this system offers, which layers the candidate
        processes had active (union over the workers' latest records, each measured by its
        fork server from ``/proc/<pid>`` -- never what the candidate's process said) and the
        workers' scratch filesystem (tmpfs with caps, or disk)."""
        reps = [r for r in self.limit_reports() if r]
        active = sorted(set().union(*(r.get("active", []) for r in reps))) if reps else []
        missing = sorted(set().union(*(r.get("missing", []) for r in reps))) if reps else []
        notes = sorted(set().union(*(r.get("notes", []) for r in reps))) if reps else []
        scratch = [w.scratch for w in self._workers if w is not None and w.scratch]
        return {"require": self.limits.require, "support": self.support,
                "candidate_processes": {"active": active, "missing": missing, "notes": notes,
                                        "measured_by": "the fork server, from /proc/<pid>"},
                "scratch": scratch[0] if scratch else None,
                "fresh_process_per_candidate": True, "uid_base": self.limits.uid_base}

    def _worker(self, i: int) -> WorkerProc:
        if self._closed:
            raise RuntimeError("SandboxPool is closed")
        w = self._workers[i]
        if w is None or w.proc.poll() is not None:
            w = self._replace(i)
        return w

    def _load(self, w: WorkerProc, batch: EpisodeBatch) -> None:
        w.send({"cmd": "load", "key": batch.key, "episodes": list(batch.episodes)})
        header, _ = w.recv(time.monotonic() + self.limits.load_timeout_s, 0)
        if not header.get("ok"):
            raise WorkerDead(f"loading the episodes failed: {header}")
        w.loaded.add(batch.key)

    def _run(self, msg: dict[str, Any], lim: Mapping[str, float], batch: EpisodeBatch | None,
             expected: int) -> EvalResult:
        i = self._idle.get()
        t0 = time.perf_counter()
        try:
            w = self._worker(i)
            try:
                w.ensure_ready()
                if batch is not None and batch.key not in w.loaded:
                    self._load(w, batch)
                header, payload = self._exchange(w, msg, lim, expected)
                if header.get("need_load") and batch is not None:
                    self._load(w, batch)
                    header, payload = self._exchange(w, msg, lim, expected)
            except WorkerDeadline:
                w.kill()
                self._replace(i)
                return EvalResult(None, CandidateError(
                    "timeout", f"the evaluation did not finish within its wall-clock backstop of "
                    f"{lim['eval_timeout_s'] * lim['wall_factor']:g} s (+{self.limits.kill_grace_s:g}"
                    " s grace); the worker was killed"),
                    0, time.perf_counter() - t0)
            except (WorkerDead, OSError, EOFError) as e:
                reason = w.death_reason() if w.proc.poll() is not None or not w.killed else str(e)
                detail = w.stderr_text()
                self._replace(i)
                extra = f" ({e})" if str(e) else ""
                return EvalResult(None, CandidateError("crash", reason + extra, detail),
                                  0, time.perf_counter() - t0)
            return self._result(header, payload, expected, i, time.perf_counter() - t0)
        finally:
            self._idle.put(i)

    def _exchange(self, w: WorkerProc, msg: Mapping[str, Any], lim: Mapping[str, float],
                  expected: int) -> tuple[dict[str, Any], bytes]:
        w.send(msg)
        deadline = (time.monotonic() + float(lim["eval_timeout_s"]) * float(lim["wall_factor"])
                    + self.limits.kill_grace_s)
        return w.recv(deadline, 8 * expected)

    def _result(self, header: Mapping[str, Any], payload: bytes, expected: int, i: int,
                parent_s: float) -> EvalResult:
        try:
            calls = int(header.get("calls", 0))
            secs = float(header.get("seconds", parent_s))
        except (TypeError, ValueError):
            return EvalResult(None, CandidateError("crash", "worker returned a malformed result"),
                              0, parent_s)
        conf = header.get("confinement")
        w = self._workers[i] if i < len(self._workers) else None
        if isinstance(conf, dict) and w is not None:
            w.limit_report = conf
        if header.get("ok"):
            try:
                lengths = [int(x) for x in header.get("lengths", [])]
            except (TypeError, ValueError):
                lengths = [-1]
            if sum(lengths) != expected or len(payload) != 8 * expected or min(lengths + [0]) < 0:
                self._replace(i)
                return EvalResult(None, CandidateError(
                    "crash", "worker returned a malformed result"), calls, secs)
            flat = np.frombuffer(payload, dtype=np.float64).copy()
            parts = np.split(flat, np.cumsum(lengths)[:-1]) if lengths else []
            return EvalResult([np.asarray(p) for p in parts], None, calls, secs)
        err = header.get("error") or {}
        try:
            error = CandidateError.from_dict(err)
        except ValueError:
            error = CandidateError("crash", f"worker returned an unknown error: {str(err)[:200]}")
        return EvalResult(None, error, calls, secs)  # the candidate's process is gone anyway


def smoke_test(cand: Candidate | str, limits: SandboxLimits | None = None, n: int | None = None,
               seed: int = 0) -> CandidateError | None:
    """Run a candidate on a few synthetic states in a fresh one-worker pool.

    Returns:
        The first failure (any :data:`~evonav.rewards.errors.KINDS` kind), or None when every
        state gave a finite scalar within bounds.
    """
    with SandboxPool(workers=1, limits=limits) as pool:
        return pool.smoke_test(cand, n=n, seed=seed)


__all__ = ["EvalResult", "SandboxPool", "smoke_test"]
