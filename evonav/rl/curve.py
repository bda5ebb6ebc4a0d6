"""The learning curve of a training: the episode outcome read from the env's final info
(:func:`episode_outcome`) and its tally (:func:`outcome_rates`: SR / CR / TR), the SB3 callback
that records finished episodes and emits one curve row per interval (:func:`curve_callback`),
and the curve's CSV file (:data:`CURVE_COLUMNS`, :func:`write_curve_csv`).

The outcome reading and tally are the single implementation shared by the component log
(:class:`evonav.rl.components.ComponentCallback`) and the eval-curve callback
(:mod:`evonav.rl.monitor`).
"""

from __future__ import annotations

import csv
import os
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

#: Columns of the learning curve table.
CURVE_COLUMNS = ("env_steps", "wall_s", "episodes", "ep_rew_mean", "ep_len_mean", "SR", "CR", "TR")


def episode_outcome(info: Mapping[str, Any]) -> str:
    """The episode outcome from the env's final info ("success"/"collision"/"timeout"/"")."""
    for key in ("outcome", "event", "status"):
        v = info.get(key)
        if isinstance(v, str):
            v = v.lower()
            if v in ("success", "reachgoal", "reach_goal", "goal"):
                return "success"
            if v.startswith("collision"):
                return "collision"
            if v in ("timeout", "time_out"):
                return "timeout"
    return ""


def outcome_rates(outcomes: Sequence[str]) -> dict[str, float]:
    """``{"SR", "CR", "TR"}``: the fractions of ``outcomes`` (values of :func:`episode_outcome`)
    that are success / collision / timeout; NaN each when there are none."""
    n = len(outcomes)
    if not n:
        return {"SR": float("nan"), "CR": float("nan"), "TR": float("nan")}
    return {"SR": outcomes.count("success") / n, "CR": outcomes.count("collision") / n,
            "TR": outcomes.count("timeout") / n}


def curve_callback(n_rows: int, total: int) -> Any:
    """An SB3 callback that emits about ``n_rows`` curve rows over ``total`` env-steps (one per
    ``total // n_rows`` env-steps; ``rows`` holds them, columns :data:`CURVE_COLUMNS`)."""
    from stable_baselines3.common.callbacks import BaseCallback

    class CurveCallback(BaseCallback):
        """Records finished episodes; emits one curve row every ``interval`` env-steps."""

        def __init__(self) -> None:
            super().__init__()
            self.rows: list[dict[str, float]] = []
            self.interval = max(1, total // max(1, n_rows))
            self._next = self.interval
            self._eps: list[tuple[float, float, str]] = []
            self._t0 = time.perf_counter()

        def _on_step(self) -> bool:
            for info in self.locals.get("infos", ()):
                ep = info.get("episode")
                if ep is not None:
                    self._eps.append((float(ep["r"]), float(ep["l"]), episode_outcome(info)))
            if self.num_timesteps >= self._next:
                self.flush()
                while self._next <= self.num_timesteps:
                    self._next += self.interval
            return True

        def flush(self) -> None:
            eps = self._eps
            row = {"env_steps": float(self.num_timesteps),
                   "wall_s": round(time.perf_counter() - self._t0, 3),
                   "episodes": float(len(eps))}
            o: Sequence[str] = ()
            if eps:
                r, l, o = zip(*eps)
                row.update(ep_rew_mean=float(np.mean(r)), ep_len_mean=float(np.mean(l)))
            else:
                row.update(ep_rew_mean=float("nan"), ep_len_mean=float("nan"))
            row.update(outcome_rates(o))
            self.rows.append(row)
            self._eps = []

    return CurveCallback()


def write_curve_csv(path: str | os.PathLike, rows: Sequence[Mapping[str, float]]) -> None:
    """Write curve rows as CSV (columns :data:`CURVE_COLUMNS`)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(CURVE_COLUMNS), extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow(r)
    os.replace(tmp, path)


__all__ = ["CURVE_COLUMNS", "episode_outcome", "outcome_rates", "curve_callback",
           "write_curve_csv"]
