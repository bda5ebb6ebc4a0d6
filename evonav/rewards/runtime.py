"""Running a validated candidate in the current process: restricted execution, the time limits
of :mod:`evonav.rewards.timers` (re-exported here), output checks and exception ->
:class:`CandidateError` translation.

This is shared by the sandbox worker (:mod:`evonav.rewards._worker`), the in-process guard for
RL training (:class:`evonav.rewards.sandbox.GuardedReward`) and the trusted in-process
reference path. It is *not* a sandbox by itself: the OS limits of the worker process are.
"""

from __future__ import annotations

import math
import sys
from types import FunctionType, TracebackType
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from evonav.rewards.episodes import Episode, frames, num_steps
from evonav.rewards.errors import CandidateError
from evonav.rewards.namespace import CuratedModule, build_modules, candidate_globals
from evonav.rewards.timers import WALL_FACTOR, CallTimeout, OneShotTimer, TickTimer  # noqa: F401
from evonav.rewards.validate import validate_source

CANDIDATE_FILENAME = "<candidate>"

RewardFn = Callable[[Mapping[str, Any], np.ndarray], Any]


def compile_candidate(source: str, func_name: str,
                      modules: Mapping[str, CuratedModule] | None = None,
                      timeout_s: float | None = None) -> FunctionType:
    """Validate, compile and execute ``source`` in a fresh restricted namespace.

    Args:
        source: the candidate source (as extracted by the loader).
        func_name: the reward function to return.
        modules: curated modules to use (built fresh if None).
        timeout_s: CPU-time limit for executing the module body (SIGPROF, with a wall-clock
            backstop ``WALL_FACTOR`` times as long; main thread only).

    Returns:
        The candidate's reward function (a plain Python function).

    Raises:
        CandidateError: load-time kinds from the validator; ``exception`` / ``timeout`` /
            ``memory`` if executing the module body fails; ``no_function`` if ``func_name`` is
            not a function after execution.
    """
    validate_source(source)
    try:
        code = compile(source, CANDIDATE_FILENAME, "exec", dont_inherit=True)
    except (SyntaxError, ValueError, RecursionError, MemoryError, OverflowError) as e:
        raise CandidateError("syntax", f"source does not compile: {type(e).__name__}: {e}") from None
    g = candidate_globals(modules)
    timer = OneShotTimer(timeout_s, f"executing the module body (imports and constants) took "
                         f"longer than {timeout_s:g} s") if timeout_s else None
    try:
        if timer is not None:
            timer.arm()
        try:
            exec(code, g)
        finally:
            if timer is not None:
                timer.uninstall()
    except CallTimeout as e:
        raise CandidateError("timeout", str(e) or "executing the module body took too long"
                             ) from None
    except BaseException as e:  # noqa: BLE001 - everything a candidate raises is reported
        raise error_from_exception(e, source, "while executing the module body") from None
    fn = g.get(func_name)
    if not isinstance(fn, FunctionType):
        raise CandidateError("no_function", f"'{func_name}' is not a function after executing the "
                                            "source")
    return fn


# ---------------------------------------------------------------------------------- output
_FAST_TYPES = (float, np.float64)


def describe(value: Any) -> str:
    """A short description of a returned value for error messages."""
    if isinstance(value, np.ndarray):
        return f"a numpy array of shape {value.shape} and dtype {value.dtype}"
    if value is None:
        return "None"
    name = type(value).__name__
    if isinstance(value, (str, bytes)):
        r = repr(value[:40])
        return f"{name} {r[:43]}{'...' if len(value) > 40 else ''}"
    if isinstance(value, (int, float, complex, np.generic)) and not isinstance(value, np.void):
        try:
            r = repr(value)
        except Exception:  # noqa: BLE001 - a value whose repr fails is still described
            return name
        return f"{name} {r[:37]}..." if len(r) > 40 else f"{name} {r}"
    try:  # containers and other objects: never their repr (it can be huge or raise)
        return f"{name} of length {len(value)}"
    except Exception:  # noqa: BLE001
        return f"a {name} object"


def check_output(value: Any, max_abs: float) -> float:
    """Check one returned reward and convert it to ``float``.

    Accepted: Python ``int`` / ``float``, NumPy integer / floating scalars and 0-d real arrays
    (what ``np.where`` on scalars returns). Rejected: ``bool`` (and ``np.bool_``), complex,
    arrays with ``ndim >= 1`` (even of size 1), ``None``, strings and everything else.

    Raises:
        CandidateError: ``wrong_type``, ``non_finite`` (NaN / inf) or ``magnitude``
            (``abs(value) > max_abs``). Nothing is clipped.
    """
    t = type(value)
    if t in _FAST_TYPES and -max_abs <= value <= max_abs:
        return float(value)
    if t is bool or isinstance(value, np.bool_):
        raise CandidateError("wrong_type", f"returned a bool ({value}); return a float")
    if isinstance(value, np.ndarray):
        if value.ndim != 0 or value.dtype.kind not in "iuf":
            raise CandidateError("wrong_type", f"returned {describe(value)}; return one float "
                                               "(e.g. float(x.sum()))")
        value = value[()]
    if isinstance(value, (int, np.integer)):
        try:
            x = float(value)
        except OverflowError:
            raise CandidateError("magnitude", f"returned an integer too large for a float "
                                              f"(>{max_abs:g})") from None
    elif isinstance(value, (float, np.floating)):
        x = float(value)
    else:
        raise CandidateError("wrong_type", f"returned {describe(value)}; return one float")
    if not math.isfinite(x):
        raise CandidateError("non_finite", f"returned {x}; the reward must be finite")
    if abs(x) > max_abs:
        raise CandidateError("magnitude", f"returned {x:.6g}; |reward| must be <= {max_abs:g}")
    return x


# ---------------------------------------------------------------------------------- errors
def _candidate_frames(tb: TracebackType | None) -> list[tuple[int, str]]:
    frames = []
    while tb is not None:
        co = tb.tb_frame.f_code
        if co.co_filename == CANDIDATE_FILENAME:
            frames.append((tb.tb_lineno, co.co_name))
        tb = tb.tb_next
    return frames


_MAX_EXC_TEXT = 500


def _exc_text(e: BaseException) -> str:
    """``"Type: message"``, trimmed; an exception whose ``str()`` raises or is huge still gives
    one short line (a message can be built to exhaust memory or time when copied)."""
    name = type(e).__name__
    try:
        a = e.args
        big = len(a) == 1 and isinstance(a[0], str) and len(a[0]) > _MAX_EXC_TEXT
        msg = a[0] if big else str(e)
        if not isinstance(msg, str):
            msg = "<message is not text>"
    except BaseException:  # noqa: BLE001 - a candidate-made exception may fail to print
        msg = "<message cannot be shown>"
    if len(msg) > _MAX_EXC_TEXT:
        msg = msg[:_MAX_EXC_TEXT] + f"... ({len(msg):,} characters)"
    return f"{name}: {msg}" if msg else name


def error_from_exception(e: BaseException, source: str, where: str = "") -> CandidateError:
    """Translate an exception raised while running a candidate into a :class:`CandidateError`.

    The message names the deepest line of the candidate's own source that was running (if
    any) and ``where`` (e.g. ``"episode 3, step 17"``); the detail is a traceback restricted to
    the candidate's lines (long recursions are shortened).
    """
    if isinstance(e, CandidateError):
        return e
    frames = _candidate_frames(e.__traceback__)
    lines = source.splitlines()
    loc = f"line {frames[-1][0]}: " if frames else ""
    suffix = f" ({where})" if where else ""
    if isinstance(e, CallTimeout):
        kind, text = "timeout", str(e) or "time limit exceeded"
    elif isinstance(e, MemoryError):
        kind, text = "memory", "MemoryError: the candidate ran out of its memory allowance"
    else:
        kind, text = "exception", _exc_text(e)
    shown = frames if len(frames) <= 8 else frames[:3] + [(-1, "")] + frames[-3:]
    detail = ["Traceback (candidate lines only, most recent call last):"]
    for ln, fname in shown:
        if ln < 0:
            detail.append(f"  ... {len(frames) - 6} more frames ...")
            continue
        detail.append(f"  line {ln}, in {fname}")
        if 1 <= ln <= len(lines):
            detail.append("    " + lines[ln - 1].strip())
    detail.append(text + suffix)
    return CandidateError(kind, f"{loc}{text}{suffix}", "\n".join(detail))


def set_recursion_limit(limit: int) -> None:
    """Lower the interpreter's recursion limit (deep recursion then fails as RecursionError)."""
    sys.setrecursionlimit(limit)


def default_modules() -> dict[str, CuratedModule]:
    """Curated modules built once per process."""
    global _MODULES
    if _MODULES is None:
        _MODULES = build_modules()
    return _MODULES


_MODULES: dict[str, CuratedModule] | None = None


def run_episodes(fn: RewardFn, source: str, episodes: Sequence[Episode], max_abs: float,
                 timer: TickTimer | None = None) -> tuple[list[np.ndarray], int]:
    """Call ``fn`` on every frame (steps 1..T) of every packed episode.

    Args:
        fn: the candidate's reward function.
        source: its source (for error messages).
        episodes: packed episodes (:func:`evonav.rewards.episodes.episode_arrays`).
        max_abs: largest accepted ``abs(reward)``.
        timer: an *entered* :class:`TickTimer`, or None for no time limit.

    Returns:
        (per-episode reward arrays of shape (T,), number of calls made).

    Raises:
        CandidateError: the first failure (any run-time kind), naming episode and step.
    """
    out: list[np.ndarray] = []
    calls = 0
    i = t = 0
    try:
        for i, ep in enumerate(episodes):
            n = num_steps(ep)
            r = np.empty(n, dtype=np.float64)
            t = 0
            for t, inst, traj in frames(ep):
                if timer is not None:
                    timer.start_call()
                v = fn(inst, traj)
                if timer is not None:
                    timer.end_call()
                calls += 1
                r[t - 1] = check_output(v, max_abs)
            out.append(r)
    except CandidateError as e:
        raise CandidateError(e.kind, f"{e.message} (episode {i}, step {t})", e.detail) from None
    except BaseException as e:  # noqa: BLE001
        raise error_from_exception(e, source, f"episode {i}, step {t}") from None
    finally:
        if timer is not None:
            timer.end_call()
    return out, calls


def run_states(fn: RewardFn, source: str,
               states: Sequence[tuple[Mapping[str, Any], np.ndarray]], max_abs: float,
               timer: TickTimer | None = None) -> tuple[np.ndarray, int]:
    """Like :func:`run_episodes` for a list of ready ``(inst, traj)`` pairs (the smoke test)."""
    r = np.empty(len(states), dtype=np.float64)
    j = 0
    try:
        for j, (inst, traj) in enumerate(states):
            if timer is not None:
                timer.start_call()
            v = fn(inst, traj)
            if timer is not None:
                timer.end_call()
            r[j] = check_output(v, max_abs)
    except CandidateError as e:
        raise CandidateError(e.kind, f"{e.message} (sample state {j})", e.detail) from None
    except BaseException as e:  # noqa: BLE001
        raise error_from_exception(e, source, f"sample state {j}") from None
    finally:
        if timer is not None:
            timer.end_call()
    return r, len(states)
