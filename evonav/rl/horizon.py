"""Stage II's short evaluation horizon with outcomes counted at the full episode length.

Stage II evaluates at ``horizon_steps`` = T_short (100 steps): an episode still running then is
*cut*, and a short evaluation scores it as a timeout although the robot may still reach the
goal, collide, or really time out later. :func:`evaluate_short_full` plays every episode once to
the full episode length (``SimConfig.time_limit``) and reads two views of it:

* the **short view**: each record truncated at T_short (:func:`truncate_record`), measured as
  the short evaluation measures it. An episode depends only on its seed and ``time_limit`` only
  decides when it stops, so these rows are the ones ``evaluate_model(..., horizon_steps=T_short)``
  gives (all columns but ``return``, whose last step a cut episode would score as a timeout);
* the **full outcome**: the outcome and length of the whole episode.

The episode table has the short view's columns plus ``cut`` (still running at T_short),
``outcome_full`` and ``steps_full``. :func:`outcome_view` is the table with the outcome columns
(``outcome``, ``success``, ``collision``, ``timeout``) and ``nav_time_s`` taken at the full
length, from which SR / CR / TR / NT are aggregated; PL, ITR and SD stay those of the first
T_short steps.

Cost (``benchmarks/stage2_horizon.py``, docs/fidelity.md "Stage II's T_short"; 50 episodes at
5 humans, 22-30 % of them cut): one full-length evaluation costs 0.5-0.7x more wall time than
the short one; replaying only the cut episodes to the full length instead (without the true
futures) cost 1.3x more, as it plays their first T_short steps twice, in smaller batches.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping, Sequence

import numpy as np
import pandas as pd

#: Columns :func:`evaluate_short_full` adds to the short view's episode table.
FULL_COLUMNS = ("cut", "outcome_full", "steps_full")


def truncate_record(record: Any, steps: int) -> Any:
    """The :class:`~evonav.sim.record.EpisodeRecord` an evaluation cut at ``steps`` actions would
    have kept: an episode that ended before keeps its arrays and outcome, a longer one its first
    ``steps`` actions with outcome ``timeout`` (the simulator's timeout takes precedence at the
    last step); both get the short ``time_limit``."""
    margin = float(record.time_limit) - float(record.info.get("timeout_time", record.time_limit))
    info = {**record.info, "timeout_time": int(steps) * float(record.dt)}
    limit = int(steps) * float(record.dt) + margin
    if record.num_steps < int(steps):
        return dataclasses.replace(record, info=info, time_limit=limit)
    n = int(steps) + 1
    arrays = {f: (None if getattr(record, f) is None else getattr(record, f)[:n])
              for f in ("robot_pos", "robot_vel", "human_pos", "human_vel", "human_radius",
                        "human_goal", "visible", "pred", "truth_future", "rewards")}
    return dataclasses.replace(record, **arrays, outcome="timeout", info=info, time_limit=limit)


def evaluate_short_full(policy: Any, seeds: Sequence[int] | Any, sim_cfg: Any, *,
                        horizon_steps: int, human_nums: Sequence[int],
                        batch_size: int, torch_threads: int | None = 1,
                        extra_columns: Mapping[str, Any] | None = None) -> pd.DataFrame:
    """Evaluate ``policy`` once at the full episode length of ``sim_cfg`` and return the short
    view's episode table with :data:`FULL_COLUMNS` (see the module docstring); one row per
    episode and H, in manifest order per H."""
    from evonav.rl.evaluate import evaluate_model
    from evonav.sim.metrics import episode_metrics

    if int(horizon_steps) < 1:
        raise ValueError(f"horizon_steps must be >= 1, got {horizon_steps}")
    short: dict[tuple[int, int], dict[str, Any]] = {}

    def on_record(r: Any) -> None:
        row = episode_metrics(truncate_record(r, int(horizon_steps)))
        short[(int(row["H"]), int(row["seed"]))] = row

    full, _ = evaluate_model(policy, seeds, sim_cfg, human_nums=list(human_nums),
                             batch_size=batch_size, torch_threads=torch_threads,
                             on_record=on_record)
    rows = []
    for h, s, o, n in zip(full["H"], full["seed"], full["outcome"], full["steps"]):
        row = dict(short[(int(h), int(s))])
        row.update({"cut": int(n) >= int(horizon_steps), "outcome_full": str(o),
                    "steps_full": int(n)})
        rows.append(row)
    out = pd.DataFrame(rows)
    for k, v in (extra_columns or {}).items():
        out[k] = v
    return out


def outcome_view(episodes: pd.DataFrame) -> pd.DataFrame:
    """The table with its outcomes at the full episode length: ``outcome``, ``success``,
    ``collision``, ``timeout`` from ``outcome_full``, ``nav_time_s`` = ``steps_full * dt`` of a
    full-length success (dt = the table's ``time_s / steps``). A table without
    ``outcome_full`` (evaluated at full length, or with outcomes at T_short) is returned as is."""
    if "outcome_full" not in episodes.columns:
        return episodes
    v = episodes.copy()
    full = v["outcome_full"].astype(str)
    dt = v["time_s"].astype(float) / v["steps"].clip(lower=1).astype(float)
    v["outcome"] = full
    v["success"] = full == "success"
    v["collision"] = full == "collision"
    v["timeout"] = full == "timeout"
    v["nav_time_s"] = np.where(v["success"], v["steps_full"].astype(float) * dt, np.nan)
    return v


def cut_share(episodes: pd.DataFrame, human_num: int, seed_col: str = "train_seed"
              ) -> float | None:
    """Mean over training seeds of the share of episodes cut at T_short at crowd size
    ``human_num`` (None: no ``cut`` column, i.e. no short horizon with full outcomes)."""
    if "cut" not in episodes.columns:
        return None
    ep = episodes[episodes["H"] == int(human_num)]
    if ep.empty:
        return None
    if seed_col not in ep.columns:
        return float(ep["cut"].astype(bool).mean())
    return float(ep.groupby(seed_col)["cut"].apply(lambda c: c.astype(bool).mean()).mean())


__all__ = ["FULL_COLUMNS", "truncate_record", "evaluate_short_full", "outcome_view", "cut_share"]
