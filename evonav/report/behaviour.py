"""Trajectory comparison (the paper's behaviour figure, ``fig:visualization``): which held-out
scenarios to draw, and the tables and panels of the chosen ones.

Selection rule (:func:`select_scenarios`), deterministic and not hand-picked:

1. scan the first ``n`` seeds of the ``test`` manifest in manifest order, with the outcome of
   each compared policy (``a``, ``b``: CrowdNav++ and EvoNav by default) on each;
2. take the first ``differing`` scanned seeds (manifest order) where the two outcomes differ;
3. then draw ``random`` seeds from the scanned seeds not yet chosen with
   ``numpy.random.default_rng(seed)`` (without replacement), listed in manifest order.

When one compared policy has no outcomes (its stage did not run), "differ" is undefined: the
``differing`` slots take the first scanned seeds instead, labelled so, and the random draw
follows as above. Fewer seeds than asked are chosen when the scan has fewer.

Tables are pandas DataFrames; distances in m, times in s.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import pandas as pd

from evonav.report.figures import markdown_table

#: Steps of human trails drawn in a panel (the robot's whole path is always drawn): 4 s.
HUMAN_TRAIL = 16
#: Columns of the scan table (one row per scanned seed x policy).
SCAN_COLUMNS = ("seed", "policy", "outcome", "time_s", "path_length_m", "min_dist_m", "itr_pct",
                "source")
#: Columns of the chosen-scenario table (``behaviour.csv``: one row per chosen seed x policy).
CHOSEN_COLUMNS = ("order", "seed", "reason", "policy", "label", "status", "outcome", "time_s",
                  "path_length_m", "min_dist_m", "itr_pct", "scan_outcome", "reproduced",
                  "setting", "H", "train_seed", "source")


def _outcomes(scan: pd.DataFrame, policy: str) -> dict[int, str]:
    g = scan[scan["policy"] == policy]
    return {int(s): str(o) for s, o in zip(g["seed"], g["outcome"])}


def select_scenarios(scan: pd.DataFrame, seeds: Sequence[int], a: str, b: str, *,
                     differing: int, random: int, seed: int = 0,
                     labels: Mapping[str, str] | None = None) -> pd.DataFrame:
    """The chosen scenarios: columns ``order`` (0..), ``seed``, ``kind`` (``differ`` |
    ``first`` | ``random``), ``reason`` (text).

    :param scan: scan table (``seed``, ``policy``, ``outcome``), any row order.
    :param seeds: the scanned seeds in manifest order (distinct).
    :param a, b: the compared policies' keys in ``scan["policy"]``.
    :param differing: k, how many differing scenarios to take first (>= 0).
    :param random: r, how many to draw at random from the rest (>= 0).
    :param seed: the RNG seed of the random draw.
    """
    if differing < 0 or random < 0:
        raise ValueError(f"differing and random must be >= 0, got {differing}, {random}")
    seeds = [int(s) for s in seeds]
    if len(set(seeds)) != len(seeds):
        raise ValueError("scanned seeds must be distinct")
    labels = dict(labels or {})
    la, lb = labels.get(a, a), labels.get(b, b)
    oa, ob = _outcomes(scan, a), _outcomes(scan, b)
    rows: list[dict[str, Any]] = []
    if oa and ob:
        diff = [s for s in seeds if s in oa and s in ob and oa[s] != ob[s]]
        for i, s in enumerate(diff[:differing]):
            rows.append({"seed": s, "kind": "differ",
                         "reason": f"outcomes differ ({la}: {oa[s]}, {lb}: {ob[s]}); "
                                   f"differing scenario {i + 1} of {len(diff)} in manifest order"})
    else:
        gone = " and ".join(x for x, o in ((la, oa), (lb, ob)) if not o)
        for s in seeds[:differing]:
            rows.append({"seed": s, "kind": "first",
                         "reason": f"first in manifest order (differing undefined: {gone} "
                                   f"missing)"})
    taken = {r["seed"] for r in rows}
    rest = [s for s in seeds if s not in taken]
    n = min(int(random), len(rest))
    if n:
        pick = np.random.default_rng(int(seed)).choice(len(rest), size=n, replace=False)
        for i in sorted(int(p) for p in pick):
            s = rest[i]
            both = (f"{la}: {oa.get(s, 'missing')}, {lb}: {ob.get(s, 'missing')}")
            rows.append({"seed": s, "kind": "random",
                         "reason": f"seeded random draw (rng seed {seed}) from the {len(rest)} "
                                   f"scanned scenarios not chosen above ({both})"})
    out = pd.DataFrame(rows, columns=["seed", "kind", "reason"])
    out.insert(0, "order", np.arange(len(out), dtype=int))
    return out


def scan_metrics(scan: pd.DataFrame, seeds: Sequence[int], a: str, b: str,
                 labels: Mapping[str, str] | None = None) -> dict[str, Any]:
    """Headline numbers of the scan: ``scanned``, ``differ_fraction`` (of the seeds where both
    compared policies have an outcome; None when one is missing), ``differ_count``, and per
    policy ``SR.<label>`` / ``CR.<label>`` on the scanned seeds."""
    labels = dict(labels or {})
    seeds = [int(s) for s in seeds]
    oa, ob = _outcomes(scan, a), _outcomes(scan, b)
    both = [s for s in seeds if s in oa and s in ob]
    out: dict[str, Any] = {"scanned": len(seeds)}
    if both:
        d = sum(oa[s] != ob[s] for s in both)
        out.update({"differ_count": int(d), "differ_fraction": round(d / len(both), 4),
                    f"only_success.{labels.get(a, a)}": int(sum(oa[s] == "success" != ob[s] for s in both)),
                    f"only_success.{labels.get(b, b)}": int(sum(ob[s] == "success" != oa[s] for s in both))})
    else:
        out.update({"differ_count": None, "differ_fraction": None})
    for pol, g in scan.groupby("policy", sort=False):
        g = g[g["seed"].isin(seeds)]
        if len(g):
            lab = labels.get(str(pol), str(pol))
            out[f"SR.{lab}"] = round(float((g["outcome"] == "success").mean()), 4)
            out[f"CR.{lab}"] = round(float((g["outcome"] == "collision").mean()), 4)
    return out


def chosen_table(chosen: pd.DataFrame, episodes: pd.DataFrame, scan: pd.DataFrame,
                 policies: Sequence[str], labels: Mapping[str, str],
                 missing: Mapping[str, str], context: Mapping[str, Any],
                 sources: Mapping[str, str], learned: Sequence[str] = ()) -> pd.DataFrame:
    """One row per chosen seed x policy (:data:`CHOSEN_COLUMNS`).

    :param episodes: the re-run episodes of the chosen seeds (``seed``, ``policy`` = key,
        ``outcome``, ``time_s``, ``path_length_m``, ``min_dist_m``, ``itr_pct``).
    :param missing: policy key -> reason, for the policies that could not be run.
    :param context: ``setting``, ``H``, ``train_seed`` (constant columns).
    :param sources: policy key -> where its model / scan came from.
    :param learned: the trained policies (their rows get ``train_seed``).
    """
    rows = []
    ep = {(int(r["seed"]), str(r["policy"])): r for _, r in episodes.iterrows()}
    sc = {(int(r["seed"]), str(r["policy"])): str(r["outcome"]) for _, r in scan.iterrows()}
    for _, c in chosen.iterrows():
        for p in policies:
            base = {"order": int(c["order"]), "seed": int(c["seed"]), "reason": c["reason"],
                    "policy": p, "label": labels.get(p, p), **dict(context),
                    "train_seed": context.get("train_seed") if p in learned else None}
            r = ep.get((int(c["seed"]), p))
            if p in missing or r is None:
                rows.append({**base, "status": "missing",
                             "source": missing.get(p, "not run on this scenario")})
                continue
            so = sc.get((int(c["seed"]), p))
            rows.append({**base, "status": "ok", "outcome": r["outcome"],
                         "time_s": float(r["time_s"]), "path_length_m": float(r["path_length_m"]),
                         "min_dist_m": float(r["min_dist_m"]), "itr_pct": float(r["itr_pct"]),
                         "scan_outcome": so, "reproduced": None if so is None else so == r["outcome"],
                         "source": sources.get(p, "")})
    return pd.DataFrame(rows, columns=list(CHOSEN_COLUMNS))


def _cell(r: pd.Series) -> str:
    if r["status"] != "ok":
        return "missing"
    return (f"{r['outcome']}, {r['time_s']:.1f} s, {r['path_length_m']:.1f} m, "
            f"min {r['min_dist_m']:.2f} m")


def wide(table: pd.DataFrame) -> pd.DataFrame:
    """One row per chosen scenario; a column per policy: ``outcome, time, path, min dist``."""
    out = []
    for (order, seed), g in table.groupby(["order", "seed"], sort=True):
        row = {"#": int(order), "seed": int(seed)}
        for _, r in g.iterrows():
            row[str(r["label"])] = _cell(r)
        row["why chosen"] = g["reason"].iloc[0]
        out.append(row)
    return pd.DataFrame(out)


def to_markdown(table: pd.DataFrame, metrics: Mapping[str, Any], missing: Mapping[str, str],
                head: str) -> str:
    w = wide(table)
    lines = [head, ""]
    if len(w):
        lines += markdown_table(w).split("\n")
    else:
        lines.append("No scenario chosen (empty scan).")
    lines += ["", "Scan of the held-out scenarios:", "",
              "| metric | value |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in metrics.items() if not isinstance(v, (dict, list))]
    for p, why in missing.items():
        lines.append(f"\nmissing: {p}: {why}")
    return "\n".join(lines) + "\n"


def to_latex(table: pd.DataFrame) -> str:
    """A tabular: scenario, policy, outcome, time (s), path (m), min distance (m)."""
    lines = [r"\begin{tabular}{rllrrr}", r"\toprule",
             r"Seed & Policy & Outcome & Time (s) & Path (m) & Min dist. (m) \\", r"\midrule"]
    for _, r in table.iterrows():
        if r["status"] != "ok":
            lines.append(rf"{int(r['seed'])} & {r['label']} & \multicolumn{{4}}{{l}}{{missing}} \\")
        else:
            lines.append(rf"{int(r['seed'])} & {r['label']} & {r['outcome']} & {r['time_s']:.1f} & "
                         rf"{r['path_length_m']:.1f} & {r['min_dist_m']:.2f} \\")
    lines += [r"\bottomrule", r"\end{tabular}"]
    return "\n".join(lines).replace("_", r"\_") + "\n"


def plot_panels(records: Mapping[tuple[int, str], Any], chosen: pd.DataFrame,
                policies: Sequence[str], labels: Mapping[str, str],
                missing: Mapping[str, str], path: str | Path, title: str = "",
                table: pd.DataFrame | None = None) -> Path:
    """Grid of trajectory panels: one row per chosen scenario, one column per policy, every
    panel on the same axes (the largest extent of all drawn episodes). Each panel is the
    project's renderer (:func:`evonav.sim.render.render_frame`) at the episode's last state with
    the whole robot path (start: black square, goal: star) and the humans' last
    :data:`HUMAN_TRAIL` steps; a missing policy's panel says why. With ``table`` (the
    :func:`chosen_table`), each panel also prints its path length and min distance."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from evonav.sim.render import ROBOT_COLOR, episode_extent, render_frame

    stats = ({} if table is None else
             {(int(r["seed"]), str(r["policy"])): r for _, r in table.iterrows() if r["status"] == "ok"})
    nr, nc = max(1, len(chosen)), max(1, len(policies))
    hw = max([episode_extent(r) for r in records.values()] or [7.0])
    fig = Figure(figsize=(3.3 * nc, 3.4 * nr + 0.4), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nr, nc, squeeze=False)
    for i, (_, c) in enumerate(chosen.iterrows()):
        for j, p in enumerate(policies):
            ax = axes[i][j]
            rec = records.get((int(c["seed"]), p))
            lab = labels.get(p, p)
            if rec is None:
                ax.set_xlim(-hw, hw)
                ax.set_ylim(-hw, hw)
                ax.set_aspect("equal")
                ax.text(0, 0, "missing:\n" + _wrap(missing.get(p, "not run"), 34), ha="center",
                        va="center", fontsize=7)
                ax.set_title(f"{lab} | seed {int(c['seed'])}", fontsize=8)
                continue
            render_frame(rec, -1, ax, trail=HUMAN_TRAIL, show_pred=False, label_humans=False,
                         half_width=hw,
                         title=f"{lab} | seed {rec.seed} | {rec.outcome} {rec.num_steps * rec.dt:.1f} s")
            ax.title.set_fontsize(8)
            rp = np.asarray(rec.robot_pos, float)
            ax.plot(rp[:, 0], rp[:, 1], color=ROBOT_COLOR, lw=1.8, zorder=4)
            ax.plot(*np.asarray(rec.robot_start, float), marker="s", color="k", ms=5, zorder=7)
            row = stats.get((int(c["seed"]), p))
            if row is not None:
                ax.text(0.02, 0.02, f"path {row['path_length_m']:.1f} m\nmin dist {row['min_dist_m']:.2f} m",
                        transform=ax.transAxes, fontsize=7, va="bottom",
                        bbox={"fc": "white", "alpha": 0.7, "lw": 0})
        axes[i][0].set_ylabel(f"#{int(c['order'])} {c['kind']}\ny [m]", fontsize=8)
    if len(chosen) == 0:
        axes[0][0].text(0.5, 0.5, "no scenario chosen", ha="center", transform=axes[0][0].transAxes)
    if title:
        fig.suptitle(title, fontsize=10)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    fig.savefig(path.with_suffix(".pdf"))
    return path


def _wrap(text: str, width: int) -> str:
    import textwrap

    return "\n".join(textwrap.wrap(str(text), width)) or str(text)


__all__ = ["SCAN_COLUMNS", "CHOSEN_COLUMNS", "select_scenarios", "scan_metrics", "chosen_table",
           "wide", "to_markdown", "to_latex", "plot_panels"]
