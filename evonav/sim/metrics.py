"""Test metrics of CrowdNav++ (SR, CR, TR, NT, PL, ITR, SD), per episode and aggregated.

Input is :class:`evonav.sim.record.EpisodeRecord` (index 0 = state at reset, index ``t`` = state
after the ``t``-th action; the env evaluates step ``t`` -- collision, goal, danger -- on state
``t``). Output is a tidy :class:`pandas.DataFrame` with one row per episode
(:func:`episodes_table`) and a per-group table (:func:`summarize`).

Definitions (``T`` = steps of the episode, ``dt`` the time step; distances centre to centre):

* **SR / CR / TR** -- fraction of episodes whose outcome is success / collision / timeout.
* **NT** -- mean over successful episodes of the time at which the robot was within the goal
  threshold, ``T * dt`` (s). With no success: NaN (``crowdnav_compat=True``: ``time_limit``, as
  CrowdNav++ prints).
* **PL** -- mean over all episodes of the robot's path length ``sum_t |p_t - p_{t-1}|`` (m).
* **ITR** -- per episode, ``100 * (intrusion steps) / T``, averaged over episodes (percent). Step
  ``t`` (``1 <= t < T``; the terminal step never counts, as in CrowdNav++'s priority chain) is an
  intrusion step when the robot's position ``p_t`` is closer than ``intrusion_dist`` (0.6 m =
  robot radius + nominal human radius) to any human's *true* future position 1..K steps ahead,
  ``record.truth_future[t]``.
* **SD** -- mean, over all intrusion steps pooled across episodes, of the closest such distance
  (m; < 0.6 by construction). NaN when no episode has an intrusion.
* **SD_paper** -- the paper's wording: mean over episodes of the episode's minimum robot--human
  centre distance over states ``0..T`` (m).

``crowdnav_compat=True`` reproduces CrowdNav++'s bookkeeping for the same trajectory. CrowdNav++
judges step ``k`` on the state *before* its action, so the event seen at our state ``T`` ends its
episode one (unobserved) action later, after ``T + 1`` steps: its ITR counts states ``0..T-1``
over ``T + 1`` steps, and its PL adds the jump from ``p_T`` to the next scenario's start (the
auto-reset observation), which must be passed in (``next_start``).
"""

from __future__ import annotations

import math
from typing import Iterable, Sequence

import numpy as np
import pandas as pd

from evonav.sim.record import OUTCOMES, EpisodeRecord

#: CrowdNav++ test-phase danger distance: robot radius 0.3 + nominal human radius 0.3 (m).
INTRUSION_DIST = 0.6

#: Aggregate metric -> unit.
METRIC_UNITS: dict[str, str] = {
    "SR": "fraction", "CR": "fraction", "TR": "fraction", "NT": "s", "PL": "m",
    "ITR": "percent", "SD": "m", "SD_paper": "m",
}

#: Columns grouping episodes in :func:`summarize`.
GROUP_COLS = ("setting", "policy", "H")


# ---------------------------------------------------------------------------------------- checks
def validate_record(record: EpisodeRecord, *, need_truth: bool = True) -> None:
    """Raise ValueError with a precise message if ``record``'s arrays are inconsistent."""
    rp = np.asarray(record.robot_pos)
    if rp.ndim != 2 or rp.shape[1] != 2 or rp.shape[0] < 2:
        raise ValueError(f"robot_pos must have shape (T+1, 2) with T >= 1, got {rp.shape}")
    T1 = rp.shape[0]
    hp = np.asarray(record.human_pos)
    if hp.ndim != 3 or hp.shape[0] != T1 or hp.shape[2] != 2:
        raise ValueError(f"human_pos must have shape ({T1}, H, 2), got {hp.shape}")
    H = hp.shape[1]
    hr = np.asarray(record.human_radius)
    if hr.shape != (T1, H):
        raise ValueError(f"human_radius must have shape ({T1}, {H}), got {hr.shape}")
    if record.outcome not in OUTCOMES:
        raise ValueError(f"outcome must be one of {OUTCOMES}, got {record.outcome!r}")
    if not (record.dt > 0):
        raise ValueError(f"dt must be positive, got {record.dt}")
    if need_truth:
        if record.truth_future is None:
            raise ValueError(f"episode seed={record.seed}: truth_future is None; ITR/SD need the "
                             "humans' true future (run the rollout with truth predictions on)")
        tf = np.asarray(record.truth_future)
        if tf.ndim != 4 or tf.shape[:2] != (T1, H) or tf.shape[3] != 2:
            raise ValueError(f"truth_future must have shape ({T1}, {H}, K, 2), got {tf.shape}")


# ------------------------------------------------------------------------------ per-step arrays
def intrusion_distances(record: EpisodeRecord) -> np.ndarray:
    """Closest centre distance from the robot to any human's true future position, per state.

    Returns:
        (T+1,) float64, metres: ``d[t] = min_{h,k} |robot_pos[t] - truth_future[t, h, k]|``
        (``inf`` when there are no humans).
    """
    validate_record(record, need_truth=True)
    rp = np.asarray(record.robot_pos, dtype=np.float64)
    tf = np.asarray(record.truth_future, dtype=np.float64)
    if tf.shape[1] == 0 or tf.shape[2] == 0:
        return np.full(rp.shape[0], np.inf)
    d = np.linalg.norm(tf - rp[:, None, None, :], axis=-1)  # (T+1, H, K)
    return d.reshape(d.shape[0], -1).min(axis=1)


def intrusion_mask(record: EpisodeRecord, intrusion_dist: float = INTRUSION_DIST, *,
                   crowdnav_compat: bool = False) -> np.ndarray:
    """Which states are judged intrusion ("Danger") states.

    Returns:
        (T+1,) bool; entry ``t`` is True for ``1 <= t < T`` with
        ``intrusion_distances(record)[t] < intrusion_dist``. Entry T (terminal step) is always
        False, entry 0 (reset) too unless ``crowdnav_compat`` (CrowdNav++ judges its first step
        on the reset state).
    """
    d = intrusion_distances(record)
    m = d < float(intrusion_dist)
    if not crowdnav_compat:
        m[0] = False
    m[-1] = False
    return m


def human_distances(record: EpisodeRecord) -> np.ndarray:
    """Centre distance robot--human for every state and human: (T+1, H) float64, metres."""
    validate_record(record, need_truth=False)
    rp = np.asarray(record.robot_pos, dtype=np.float64)
    hp = np.asarray(record.human_pos, dtype=np.float64)
    return np.linalg.norm(hp - rp[:, None, :], axis=-1)


def path_length(record: EpisodeRecord, *, crowdnav_compat: bool = False,
                next_start: Sequence[float] | np.ndarray | None = None) -> float:
    """Robot path length (m).

    Args:
        record: the episode.
        crowdnav_compat: reproduce CrowdNav++: add the jump ``|next_start - p_T|`` to the
            auto-reset observation.
        next_start: (2,) start position of the scenario the env auto-resets to after this
            episode; required when ``crowdnav_compat``.
    """
    validate_record(record, need_truth=False)
    rp = np.asarray(record.robot_pos, dtype=np.float64)
    steps = np.linalg.norm(np.diff(rp, axis=0), axis=1)
    if not crowdnav_compat:
        return float(steps.sum())
    if next_start is None:
        raise ValueError("crowdnav_compat path length needs next_start (the auto-reset start)")
    ns = np.asarray(next_start, dtype=np.float64)
    if ns.shape != (2,):
        raise ValueError(f"next_start must have shape (2,), got {ns.shape}")
    return float(steps.sum() + np.linalg.norm(ns - rp[-1]))


# ----------------------------------------------------------------------------- per-episode rows
def episode_metrics(record: EpisodeRecord, *, intrusion_dist: float = INTRUSION_DIST,
                    crowdnav_compat: bool = False,
                    next_start: Sequence[float] | np.ndarray | None = None) -> dict:
    """One tidy row of metrics for one episode.

    Keys (units in the name or below): ``seed, setting, policy, H, outcome, success, collision,
    timeout, steps`` (T), ``time_s`` (T*dt, episode duration), ``nav_time_s`` (T*dt if success
    else NaN), ``path_length_m``, ``intrusion_steps``, ``itr_pct`` (100*intrusion_steps/T; /(T+1) with ``crowdnav_compat``),
    ``intrusion_dist_sum_m`` and ``intrusion_dist_sqsum_m2`` (sum and sum of squares over this
    episode's intrusion steps of the closest future distance, for pooled SD),
    ``intrusion_dist_mean_m`` (NaN if none), ``min_dist_m`` (minimum robot--human centre distance
    over states 0..T), ``min_gap_m`` (same, surface to surface), ``return`` (sum of env rewards).
    """
    validate_record(record, need_truth=True)
    T = record.num_steps
    d_future = intrusion_distances(record)
    mask = intrusion_mask(record, intrusion_dist, crowdnav_compat=crowdnav_compat)
    itr_steps = T + 1 if crowdnav_compat else T
    n_intr = int(mask.sum())
    dvals = d_future[mask]
    dh = human_distances(record)
    H = record.num_humans
    if H:
        gap = dh - np.asarray(record.human_radius, dtype=np.float64) - float(record.robot_radius)
        min_dist, min_gap = float(dh.min()), float(gap.min())
    else:
        min_dist = min_gap = math.inf
    time_s = T * float(record.dt)
    return {
        "seed": int(record.seed),
        "setting": str(record.setting),
        "policy": str(record.policy),
        "H": H,
        "outcome": record.outcome,
        "success": record.outcome == "success",
        "collision": record.outcome == "collision",
        "timeout": record.outcome == "timeout",
        "steps": T,
        "time_s": time_s,
        "nav_time_s": time_s if record.outcome == "success" else math.nan,
        "path_length_m": path_length(record, crowdnav_compat=crowdnav_compat,
                                     next_start=next_start),
        "intrusion_steps": n_intr,
        "itr_pct": 100.0 * n_intr / itr_steps,
        "intrusion_dist_sum_m": float(dvals.sum()),
        "intrusion_dist_sqsum_m2": float(np.square(dvals).sum()),
        "intrusion_dist_mean_m": float(dvals.mean()) if n_intr else math.nan,
        "min_dist_m": min_dist,
        "min_gap_m": min_gap,
        "return": float(np.asarray(record.rewards, dtype=np.float64)[1:].sum()),
        "time_limit_s": float(record.time_limit),
    }


def episodes_table(records: Iterable[EpisodeRecord], *, intrusion_dist: float = INTRUSION_DIST,
                   crowdnav_compat: bool = False,
                   next_starts: Sequence[Sequence[float]] | None = None) -> pd.DataFrame:
    """Tidy per-episode table: one row per record (columns of :func:`episode_metrics`).

    ``next_starts[i]`` is episode ``i``'s auto-reset start, needed only with ``crowdnav_compat``.
    """
    records = list(records)
    if crowdnav_compat and (next_starts is None or len(next_starts) != len(records)):
        raise ValueError("crowdnav_compat needs next_starts with one (2,) entry per record")
    rows = [episode_metrics(r, intrusion_dist=intrusion_dist, crowdnav_compat=crowdnav_compat,
                            next_start=None if next_starts is None else next_starts[i])
            for i, r in enumerate(records)]
    if not rows:
        return pd.DataFrame(columns=list(_EMPTY_COLUMNS))
    return pd.DataFrame(rows)


_EMPTY_COLUMNS = ("seed", "setting", "policy", "H", "outcome", "success", "collision", "timeout",
                  "steps", "time_s", "nav_time_s", "path_length_m", "intrusion_steps", "itr_pct",
                  "intrusion_dist_sum_m", "intrusion_dist_sqsum_m2", "intrusion_dist_mean_m",
                  "min_dist_m", "min_gap_m", "return", "time_limit_s")


# ---------------------------------------------------------------------------------- aggregation
def _std(x: np.ndarray) -> float:
    return float(np.std(x, ddof=1)) if x.size > 1 else math.nan


def aggregate(df: pd.DataFrame, *, crowdnav_compat: bool = False) -> dict[str, float]:
    """Aggregate metrics over all rows of an episodes table.

    Returns a flat dict: ``SR, CR, TR`` (fractions), ``NT`` (s), ``PL`` (m), ``ITR`` (percent),
    ``SD`` (m, pooled over intrusion steps), ``SD_paper`` (m), each with ``<name>_std`` (sample
    std over episodes; over pooled intrusion steps for SD), plus counts ``episodes``,
    ``successes``, ``collisions``, ``timeouts``, ``intrusion_steps``.

    NT with no successful episode is NaN, or the (common) time limit when ``crowdnav_compat``.
    """
    missing = [c for c in _EMPTY_COLUMNS if c not in df.columns]
    if missing:
        raise ValueError(f"not an episodes table: missing columns {missing}")
    n = len(df)
    if n == 0:
        raise ValueError("cannot aggregate an empty episodes table")
    succ = df["success"].to_numpy(dtype=bool)
    coll = df["collision"].to_numpy(dtype=bool)
    tout = df["timeout"].to_numpy(dtype=bool)
    nt = df["nav_time_s"].to_numpy(dtype=float)[succ]
    if succ.any():
        NT, NT_std = float(nt.mean()), _std(nt)
    elif crowdnav_compat:
        NT, NT_std = float(df["time_limit_s"].max()), math.nan
    else:
        NT, NT_std = math.nan, math.nan
    n_intr = int(df["intrusion_steps"].sum())
    s1 = float(df["intrusion_dist_sum_m"].sum())
    s2 = float(df["intrusion_dist_sqsum_m2"].sum())
    if n_intr:
        SD = s1 / n_intr
        SD_std = math.sqrt(max(s2 - n_intr * SD * SD, 0.0) / (n_intr - 1)) if n_intr > 1 \
            else math.nan
    else:
        SD, SD_std = math.nan, math.nan
    pl = df["path_length_m"].to_numpy(dtype=float)
    itr = df["itr_pct"].to_numpy(dtype=float)
    md = df["min_dist_m"].to_numpy(dtype=float)
    return {
        "episodes": n,
        "successes": int(succ.sum()),
        "collisions": int(coll.sum()),
        "timeouts": int(tout.sum()),
        "intrusion_steps": n_intr,
        "SR": float(succ.mean()), "SR_std": _std(succ.astype(float)),
        "CR": float(coll.mean()), "CR_std": _std(coll.astype(float)),
        "TR": float(tout.mean()), "TR_std": _std(tout.astype(float)),
        "NT": NT, "NT_std": NT_std,
        "PL": float(pl.mean()), "PL_std": _std(pl),
        "ITR": float(itr.mean()), "ITR_std": _std(itr),
        "SD": SD, "SD_std": SD_std,
        "SD_paper": float(md.mean()), "SD_paper_std": _std(md),
    }


def summarize(df: pd.DataFrame, by: Sequence[str] = GROUP_COLS, *,
              crowdnav_compat: bool = False) -> pd.DataFrame:
    """Per-group aggregate table: one row per ``by`` group, columns of :func:`aggregate`.

    Metric ``M`` is in column ``M`` and its standard deviation in ``M_std``;
    :func:`format_summary` renders ``mean ± std`` strings.
    """
    by = list(by)
    missing = [c for c in by if c not in df.columns]
    if missing:
        raise ValueError(f"group columns {missing} not in the episodes table")
    if len(df) == 0:
        raise ValueError("cannot summarize an empty episodes table")
    rows = []
    for key, g in df.groupby(by, sort=True, dropna=False):
        key = key if isinstance(key, tuple) else (key,)
        rows.append({**dict(zip(by, key)), **aggregate(g, crowdnav_compat=crowdnav_compat)})
    return pd.DataFrame(rows)


def format_summary(summary: pd.DataFrame, metrics: Sequence[str] = tuple(METRIC_UNITS),
                   digits: int = 2) -> pd.DataFrame:
    """``mean ± std`` strings for display; SR/CR/TR shown in percent. Group columns kept."""
    keep = [c for c in summary.columns if c in GROUP_COLS or c == "episodes"]
    out = summary[keep].copy()
    for m in metrics:
        scale = 100.0 if METRIC_UNITS[m] == "fraction" else 1.0
        unit = "%" if scale == 100.0 else METRIC_UNITS[m].replace("percent", "%")
        vals = []
        for mu, sd in zip(summary[m], summary[f"{m}_std"]):
            if not np.isfinite(mu):
                vals.append("n/a")
            elif np.isfinite(sd):
                vals.append(f"{mu * scale:.{digits}f} ± {sd * scale:.{digits}f}")
            else:
                vals.append(f"{mu * scale:.{digits}f}")
        out[f"{m} [{unit}]"] = vals
    return out


def flat_metrics(summary: pd.DataFrame, by: Sequence[str] = ("policy", "setting"),
                 metrics: Sequence[str] = tuple(METRIC_UNITS)) -> dict[str, float | int | None]:
    """Flat ``{"<policy>.<setting>.<metric>": value}`` dict for ``dvc metrics show`` (plus the
    episode count as ``<policy>.<setting>.episodes``).

    NaN becomes None (JSON null). Group values are joined with ``.`` in the order of ``by``.
    """
    out: dict[str, float | int | None] = {}
    prefixes = [".".join(str(row[c]) for c in by) for _, row in summary.iterrows()]
    if len(set(prefixes)) != len(prefixes):
        raise ValueError(f"summary rows are not unique by {list(by)}; add a column to 'by'")
    for prefix, (_, row) in zip(prefixes, summary.iterrows()):
        for m in metrics:
            v = float(row[m])
            out[f"{prefix}.{m}"] = v if math.isfinite(v) else None
        out[f"{prefix}.episodes"] = int(row["episodes"])
    return out
