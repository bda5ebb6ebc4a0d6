"""Reward-component logging during training (the statistics Eureka's reward reflection reads).

A component-logging candidate defines ``compute_reward_terms(inst, traj)`` returning
``(total, {name: value})`` next to the usual ``compute_reward(inst, traj) -> float`` (which
returns the total, see :func:`evonav.search.reward_design.with_components`). During training the
env calls :class:`ComponentReward`, which runs the terms function under the same in-process
protections as :class:`~evonav.rewards.sandbox.GuardedReward` (it *is* one), hands the total to
the env and keeps the components; :class:`ComponentCallback` (an SB3 callback) turns them into
one row per tenth of training: the mean per-step value of every component over that window.
:func:`summarise` gives each component's max / mean / min over the rows.

The component dict is written by untrusted code, so it is read defensively: at most
:data:`MAX_COMPONENTS` names (sorted, the rest counted as dropped), names cut to
:data:`MAX_NAME` characters of ``[A-Za-z0-9_]``, values only real finite numbers within the
reward bound (anything else is counted as ``invalid`` and skipped). A return value that is not
``(number, dict)`` is a ``wrong_type`` failure of the candidate, like any other bad reward.
"""

from __future__ import annotations

import csv
import math
import os
import re
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from evonav.rl.curve import episode_outcome, outcome_rates

#: The name of the component-returning function in a component-logging candidate.
TERMS_FUNC = "compute_reward_terms"
#: At most this many components are logged per candidate.
MAX_COMPONENTS = 16
#: Component names are cut to this many characters.
MAX_NAME = 40
#: Training is summarised in this many windows (Eureka: every tenth of training).
WINDOWS = 10

_BAD_CHARS = re.compile(r"[^A-Za-z0-9_]")
#: Row keys of the log itself; a component of the same name is logged as ``c_<name>``.
RESERVED = frozenset({"env_steps", "episodes", "SR", "ep_len", "total"})


def _number(v: Any, max_abs: float) -> float | None:
    """``v`` as a finite float within ``max_abs``, or None (bools and non-numbers too)."""
    if isinstance(v, (bool, np.bool_)):
        return None
    if isinstance(v, np.ndarray):
        if v.shape != () or v.dtype.kind not in "iuf":
            return None
        v = v.item()
    if not isinstance(v, (int, float, np.integer, np.floating)):
        return None
    try:
        x = float(v)
    except (OverflowError, TypeError, ValueError):
        return None
    return x if math.isfinite(x) and abs(x) <= max_abs else None


def clean_components(parts: Any, max_abs: float = 1e6) -> tuple[dict[str, float], int, int]:
    """The loggable part of a candidate's component dict.

    Returns:
        ``(components, invalid, dropped)``: ``{name: value}`` for at most
        :data:`MAX_COMPONENTS` sanitised names; ``invalid`` values that were not finite real
        numbers within ``max_abs`` (or whose key was not a string); ``dropped`` entries past the
        limit.
    """
    if not isinstance(parts, dict):
        return {}, 1, 0
    keys = [k for k in parts.keys() if isinstance(k, str)]
    invalid = len(parts) - len(keys)
    keys.sort()
    dropped = max(0, len(keys) - MAX_COMPONENTS)
    out: dict[str, float] = {}
    for k in keys[:MAX_COMPONENTS]:
        name = _BAD_CHARS.sub("_", k)[:MAX_NAME] or "_"
        name = f"c_{name}" if name in RESERVED else name
        x = _number(parts[k], max_abs)
        if x is None or name in out:
            invalid += 1
            continue
        out[name] = x
    return out, invalid, dropped


class ComponentLog:
    """Running sums of the components of the current window (and counters over the run)."""

    def __init__(self) -> None:
        self.sums: dict[str, float] = {}
        self.counts: dict[str, int] = {}
        self.total_sum = 0.0
        self.steps = 0
        self.invalid = 0
        self.dropped = 0

    def add(self, total: float, parts: Mapping[str, float], invalid: int = 0,
            dropped: int = 0) -> None:
        self.steps += 1
        self.total_sum += total
        self.invalid += invalid
        self.dropped += dropped
        for k, v in parts.items():
            if k not in self.sums and len(self.sums) >= MAX_COMPONENTS:
                self.dropped += 1
                continue
            self.sums[k] = self.sums.get(k, 0.0) + v
            self.counts[k] = self.counts.get(k, 0) + 1

    def take_window(self) -> dict[str, float]:
        """Mean per-step value of each component (and ``total``) since the last window, over
        all steps of the window (a component absent on a step counts 0 there, as Eureka's dense
        component tensors do); components never seen in the window are left out."""
        row = {k: self.sums[k] / self.steps for k in sorted(self.sums) if self.counts[k]}
        if self.steps:
            row["total"] = self.total_sum / self.steps
        self.sums = {k: 0.0 for k in self.sums}
        self.counts = {k: 0 for k in self.counts}
        self.total_sum, self.steps = 0.0, 0
        return row


def _guarded_base() -> type:
    from evonav.rewards.sandbox import GuardedReward

    return GuardedReward


class ComponentReward(_guarded_base()):  # type: ignore[misc]
    """A :class:`~evonav.rewards.sandbox.GuardedReward` over ``compute_reward_terms`` that returns
    the total to the env and keeps the components in :attr:`log` (see the module docstring).

    Args:
        source: candidate source defining ``terms_func``.
        terms_func: the component-returning function (:data:`TERMS_FUNC`).
        limits: sandbox limits (``call_timeout_s``, ``max_abs_reward``), as for GuardedReward.
    """

    def __init__(self, source: str, terms_func: str = TERMS_FUNC, limits: Any = None) -> None:
        from evonav.rewards.loader import load_candidate

        super().__init__(load_candidate(source, terms_func), limits)
        self.log = ComponentLog()
        inner = self.fn
        max_abs = self._max_abs

        def split(inst: Any, traj: Any) -> Any:
            from evonav.rewards.errors import CandidateError

            out = inner(inst, traj)
            if not (isinstance(out, tuple) and len(out) == 2 and isinstance(out[1], dict)):
                raise CandidateError("wrong_type", f"{terms_func} must return (total, dict of "
                                     f"components), got {type(out).__name__}")
            total, parts = out
            clean, invalid, dropped = clean_components(parts, max_abs)
            x = _number(total, max_abs)
            if x is not None:
                self.log.add(x, clean, invalid, dropped)
            return total  # checked by GuardedReward like any reward

        self.fn = split


def _callback_base() -> type:
    from stable_baselines3.common.callbacks import BaseCallback

    return BaseCallback


class ComponentCallback(_callback_base()):  # type: ignore[misc]
    """Closes a component window every ``total_steps / windows`` env-steps (and at the end).

    Rows: ``{"env_steps", "episodes", "SR", "ep_len", <component>: mean per-step value,
    "total"}``; ``SR`` / ``ep_len`` are the success rate and mean length (steps) of the episodes
    that ended in the window (NaN if none); outcomes are read and tallied as for the learning
    curve (:func:`evonav.rl.curve.episode_outcome`, :func:`~evonav.rl.curve.outcome_rates`)."""

    def __init__(self, log: ComponentLog, total_steps: int, windows: int = WINDOWS) -> None:
        super().__init__()
        self.comp_log = log
        self.interval = max(1, int(total_steps) // max(1, int(windows)))
        self._next = self.interval
        self.rows: list[dict[str, float]] = []
        self._outs: list[str] = []
        self._lens: list[float] = []

    def _on_step(self) -> bool:
        for info in self.locals.get("infos", ()):
            ep = info.get("episode")
            if ep is not None:
                self._outs.append(episode_outcome(info))
                self._lens.append(float(ep.get("l", float("nan"))))
        if self.num_timesteps >= self._next:
            self.flush()
            while self._next <= self.num_timesteps:
                self._next += self.interval
        return True

    def flush(self) -> None:
        row: dict[str, float] = {"env_steps": float(self.num_timesteps),
                                 "episodes": float(len(self._outs)),
                                 "SR": outcome_rates(self._outs)["SR"],
                                 "ep_len": float(np.mean(self._lens)) if self._lens
                                 else float("nan")}
        row.update(self.comp_log.take_window())
        self.rows.append(row)
        self._outs, self._lens = [], []

    def _on_training_end(self) -> None:
        if self.comp_log.steps:
            self.flush()


def component_callback(reward: Any, total_steps: int) -> ComponentCallback | None:
    """The callback for ``reward`` when it logs components, else None (the hook in
    :func:`evonav.rl.train.train_candidate`)."""
    log = getattr(reward, "log", None)
    if not isinstance(log, ComponentLog):
        return None
    return ComponentCallback(log, total_steps)


def summarise(rows: Sequence[Mapping[str, float]]) -> dict[str, dict[str, Any]]:
    """Per component (and ``SR``, ``total``): the window values and their max / mean / min
    (NaN windows left out)."""
    names: list[str] = []
    for r in rows:
        for k in r:
            if k not in ("env_steps", "episodes") and k not in names:
                names.append(k)
    out: dict[str, dict[str, Any]] = {}
    for k in names:
        vals = [float(r[k]) for r in rows if k in r and math.isfinite(float(r[k]))]
        out[k] = {"values": vals,
                  "max": max(vals) if vals else None,
                  "mean": float(np.mean(vals)) if vals else None,
                  "min": min(vals) if vals else None}
    return out


def finish(cb: ComponentCallback, outdir: str | os.PathLike) -> dict[str, Any]:
    """Write ``outdir/components.csv`` and return what goes into ``TrainResult.extra``."""
    rows = cb.rows
    cols = ["env_steps", "episodes"] + [k for k in summarise(rows)]
    path = Path(outdir) / "components.csv"
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow(r)
    return {"rows": rows, "invalid": cb.comp_log.invalid, "dropped": cb.comp_log.dropped}


__all__ = ["TERMS_FUNC", "ComponentReward", "ComponentCallback", "ComponentLog",
           "clean_components", "component_callback", "summarise", "finish"]
