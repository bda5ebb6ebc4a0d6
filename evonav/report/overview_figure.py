"""The overview's main figure: a compact summary of a run from what its stages wrote.

Panels (each says "missing (stage not run)" when its input is absent):

* top row, one per setting: the main table at H -- SR / CR / TR (%) per method, ours as bars
  with the std over training seeds as error bars, the paper's Table 1 values as black ticks;
* Stage I: best Score1 per generation (``out/stage1/<s>/convergence.json``);
* Stage II / III: the best SR over lineages per refinement round (``history.csv``);
* cost: search CPU-hours and GPU-hours per method (``out/cost/cost.csv``, part ``search``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import pandas as pd
from matplotlib.ticker import MaxNLocator

from evonav.report.overview import MISSING, read_json

ROWS = ("SF", "ORCA", "DS-RNN", "CrowdNav++", "Eureka", "CARD", "EvoNav")
RATES = ("SR", "CR", "TR")
TITLES = {"random": "w/ random", "no_random": "w/o random"}


def _missing(ax: Any, what: str) -> None:
    ax.text(0.5, 0.5, f"{what}:\n{MISSING}", ha="center", va="center", transform=ax.transAxes,
            fontsize=8, color="0.4")
    ax.set_xticks([])
    ax.set_yticks([])


def main_table_panel(ax: Any, long: pd.DataFrame | None, setting: str, h: Any) -> None:
    if long is None or not len(long):
        _missing(ax, f"main table ({TITLES.get(setting, setting)})")
        return
    d = long[(long["setting"] == setting) & long["metric"].isin(RATES)]
    methods = [m for m in ROWS if m in set(d["method"])]
    x = np.arange(len(methods))
    w = 0.27
    for k, m in enumerate(RATES):
        g = d[d["metric"] == m].set_index("method").reindex(methods)
        xs = x + (k - 1) * w
        ours = g["ours"].to_numpy(float)
        ax.bar(xs, np.nan_to_num(ours), w, yerr=np.nan_to_num(g["ours_std"].to_numpy(float)),
               capsize=2, color=f"C{k + 2}", label=f"{m} ours")
        ax.plot(xs, g["paper"].to_numpy(float), ls="none", marker="_", ms=9, mew=2, color="k",
                label="paper (ticks)" if k == 0 else None)
        for xi, v in zip(xs, ours):
            if not math.isfinite(v):
                ax.text(xi, 2, "n/a", rotation=90, ha="center", va="bottom", fontsize=6)
    ax.set_xticks(x, methods, fontsize=7)
    ax.set_ylim(0, 105)
    ax.set_ylabel("%")
    ax.set_title(f"main table, {TITLES.get(setting, setting)}, H = {h}", fontsize=9)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=6, ncol=4, loc="upper left")


def stage1_panel(ax: Any, root: Path, settings: Sequence[str]) -> None:
    drawn = False
    for i, s in enumerate(settings):
        conv = read_json(root / "out/stage1" / s / "convergence.json")
        if not isinstance(conv, list) or not conv:
            continue
        g = [r["generation"] for r in conv]
        ax.plot(g, [np.nan if r.get("best") is None else r["best"] for r in conv], marker="o",
                color=f"C{i}", label=f"best, {TITLES.get(s, s)}")
        ax.plot(g, [np.nan if r.get("mean") is None else r["mean"] for r in conv], ls="--",
                color=f"C{i}", alpha=0.6, label=f"mean, {TITLES.get(s, s)}")
        drawn = True
    if not drawn:
        _missing(ax, "Stage I convergence")
        return
    ax.set_xlabel("generation")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylabel("Score1")
    ax.set_title("Stage I convergence", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6)


def refine_panel(ax: Any, root: Path, settings: Sequence[str]) -> None:
    drawn = False
    for i, s in enumerate(settings):
        for stage, ls in (("stage2", "--"), ("stage3", "-")):
            f = root / "out" / stage / s / "history.csv"
            if not f.is_file():
                continue
            h = pd.read_csv(f)
            if not {"round", "SR"} <= set(h.columns) or not len(h):
                continue
            best = h.groupby("round")["SR"].max() * 100
            ax.plot(best.index, best.to_numpy(float), ls=ls, marker="o", color=f"C{i}",
                    label=f"{'II' if stage == 'stage2' else 'III'}, {TITLES.get(s, s)}")
            drawn = True
    if not drawn:
        _missing(ax, "Stage II / III refinement")
        return
    ax.set_xlabel("round")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylim(-3, 103)
    ax.set_ylabel("best SR (%) (selection manifests)")
    ax.set_title("Stage II (dashed) / III (solid)", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6)


def cost_panel(ax: Any, root: Path, settings: Sequence[str]) -> None:
    f = root / "out/cost/cost.csv"
    try:
        c = pd.read_csv(f)
        c = c[(c["part"] == "search") & c["quantity"].isin(["cpu_h", "gpu_h"]) & (c["status"] == "ok")]
        s = next(x for x in settings if (c["setting"] == x).any())
    except (OSError, KeyError, StopIteration, ValueError):
        _missing(ax, "cost")
        return
    c = c[c["setting"] == s]
    p = c.pivot_table(index="method", columns="quantity", values="value", aggfunc="sum")
    x = np.arange(len(p))
    for k, q in enumerate(("cpu_h", "gpu_h")):
        if q in p:
            ax.bar(x + (k - 0.5) * 0.4, p[q].to_numpy(float), 0.4, label=q.replace("_h", "-hours"),
                   color=f"C{k + 5}")
    ax.set_xticks(x, list(p.index), fontsize=7, rotation=20)
    ax.set_title(f"search cost, {TITLES.get(s, s)} (ours)", fontsize=9)
    ax.set_ylabel("hours")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=6)


def plot_overview(root: str | Path, facts: Mapping[str, Any], path: str | Path) -> Path:
    """Write the main figure (PNG + PDF) of the run under ``root``; ``facts`` from
    :func:`evonav.report.overview.run_facts` (preset, settings, H). A smoke run says so in the
    title."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    root = Path(root)
    settings = list(facts.get("settings") or ["random"])
    lf = root / "out/table_main/main_table.csv"
    long = pd.read_csv(lf) if lf.is_file() else None
    fig = Figure(figsize=(13, 7.6), layout="constrained")
    FigureCanvasAgg(fig)
    gs = fig.add_gridspec(2, 3, height_ratios=[1.1, 1])
    top = gs[0, :].subgridspec(1, len(settings))
    for i, s in enumerate(settings):
        main_table_panel(fig.add_subplot(top[0, i]), long, s, facts.get("H"))
    stage1_panel(fig.add_subplot(gs[1, 0]), root, settings)
    refine_panel(fig.add_subplot(gs[1, 1]), root, settings)
    cost_panel(fig.add_subplot(gs[1, 2]), root, settings)
    preset = str(facts.get("preset", "?"))
    title = f"EvoNav reproduction: {preset} preset, H = {facts.get('H')}, settings {', '.join(settings)}"
    if "smoke" in preset:
        title = "SMOKE RUN (tiny budgets: numbers are not results) - " + title
    fig.suptitle(title, fontsize=11, color="red" if "smoke" in preset else "black")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    fig.savefig(path.with_suffix(".pdf"))
    return path


__all__ = ["plot_overview"]
