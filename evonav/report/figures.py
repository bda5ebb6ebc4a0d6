"""Figures of the paper, as PNG (and PDF) files made with matplotlib (no browser, no CDN), and the
small text formatters the report tables share (:func:`markdown_table`, :func:`mean_std`)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

OUTCOME_COLOURS = {"success": "tab:green", "collision": "tab:red", "timeout": "tab:orange"}


def save_figure(fig, path: str | Path, dpi: int = 130) -> Path:
    """Write ``fig`` to ``path`` (PNG) and beside it as PDF, creating folders; closes ``fig``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    fig.savefig(path.with_suffix(".pdf"))
    plt.close(fig)
    return path


def markdown_table(table: Any) -> str:
    """A DataFrame as a GitHub Markdown table (header, rule, one line per row; values ``str()``)."""
    cols = list(table.columns)
    lines = ["| " + " | ".join(str(c) for c in cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(str(v) for v in r) + " |" for r in table.itertuples(index=False)]
    return "\n".join(lines)


def mean_std(v: float, sd: float, digits: int = 2, pm: str = "±") -> str:
    """``"v ± sd"`` with ``digits`` decimals (``pm`` the sign, e.g. LaTeX's ``$\\pm$``); a
    non-finite ``sd`` is left out and a non-finite ``v`` gives ``"–"``."""
    if not math.isfinite(v):
        return "–"
    return f"{v:.{digits}f}" + (f" {pm} {sd:.{digits}f}" if math.isfinite(sd) else "")


def _save(fig, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130, bbox_inches="tight")
    if path.suffix == ".png":
        fig.savefig(path.with_suffix(".pdf"), bbox_inches="tight")
    plt.close(fig)
    return path


def plot_scenario_trajectories(scenario: Any, path: str | Path, title: str | None = None) -> Path:
    """One Stage I scenario: its trajectories coloured by outcome, labelled by behaviour, with
    the humans' paths in grey (the paper's Stage I illustration)."""
    eps = scenario.episodes
    longest = max(eps, key=lambda e: e.num_steps)
    fig, ax = plt.subplots(figsize=(6.4, 6.0))
    hp = longest.human_pos
    for h in range(hp.shape[1]):
        ax.plot(hp[:, h, 0], hp[:, h, 1], color="0.8", lw=0.6, zorder=1)
    for e, b in zip(eps, scenario.behaviours):
        c = OUTCOME_COLOURS[e.outcome]
        ax.plot(e.robot_pos[:, 0], e.robot_pos[:, 1], color=c, lw=1.6, zorder=3)
        ax.plot(*e.robot_pos[-1], marker="x" if e.outcome == "collision" else "o", color=c, zorder=4)
        ax.annotate(b, e.robot_pos[-1], fontsize=7, xytext=(3, 3), textcoords="offset points")
    e0 = eps[0]
    ax.plot(*e0.robot_start, marker="s", color="k", ms=8, zorder=5, label="start")
    ax.plot(*e0.robot_goal, marker="*", color="gold", mec="k", ms=14, zorder=5, label="goal")
    for o, c in OUTCOME_COLOURS.items():
        ax.plot([], [], color=c, label=o)
    ax.set_xlim(-9, 9)
    ax.set_ylim(-9, 9)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="upper right", fontsize=7)
    ax.set_title(title or f"scenario {scenario.seed}: {len(eps)} trajectories")
    return _save(fig, path)


def plot_convergence(rows: Sequence[dict], path: str | Path, title: str = "Stage I") -> Path:
    """Best and mean Score1 per generation (rows from ``Stage1Search.convergence()``)."""
    g = [r["generation"] for r in rows]
    best = [np.nan if r["best"] is None else r["best"] for r in rows]
    mean = [np.nan if r["mean"] is None else r["mean"] for r in rows]
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    ax.plot(g, best, marker="o", label="best")
    ax.plot(g, mean, marker=".", ls="--", label="mean (valid)")
    ax.set_xlabel("generation")
    ax.set_ylabel("Score1 (Spearman)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    return _save(fig, path)


def round_metrics_figure(history: Any, title: str = "",
                         metrics: Sequence[str] = ("SR", "CR", "TR", "ITR")):
    """The figure of :func:`plot_round_metrics` (not saved). Constrained layout keeps the
    figure title clear of the panel titles."""
    fig, axes = plt.subplots(1, len(metrics), figsize=(3.2 * len(metrics), 3.0), squeeze=False,
                             layout="constrained")
    for ax, m in zip(axes[0], metrics):
        for k, g in history.groupby("lineage"):
            ax.plot(g["round"], g[m].astype(float), marker="o", label=f"c{int(k):02d}")
        ax.set_title(m)
        ax.set_xlabel("round")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=6)
    fig.suptitle(title)
    return fig


def plot_round_metrics(history: Any, path: str | Path, title: str = "",
                       metrics: Sequence[str] = ("SR", "CR", "TR", "ITR")) -> Path:
    """Per-round metric trajectories of every lineage (rows of ``RefineSearch.history_table()``)."""
    return _save(round_metrics_figure(history, title, metrics), path)


def plot_learning_curves(population: Sequence[Any], path: str | Path, title: str = "") -> Path:
    """Training curves (episode return and success rate vs env-steps) of a population; each
    individual carries its trainings under ``extra["train"][i]["curve"]``."""
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.2), layout="constrained")
    for ind in population:
        for run in ind.extra.get("train", []):
            c = run.get("curve") or []
            if not c:
                continue
            x = [r["env_steps"] for r in c]
            a1.plot(x, [r.get("ep_rew_mean") for r in c], lw=1, label=ind.id)
            a2.plot(x, [r.get("SR") for r in c], lw=1, label=ind.id)
    a1.set_title("episode return (train)")
    a2.set_title("success rate (train)")
    for a in (a1, a2):
        a.set_xlabel("env-steps")
        a.grid(alpha=0.3)
    a1.legend(fontsize=6)
    fig.suptitle(title)
    return _save(fig, path)
