"""The paper's stage ablation (Table 2, label ``tab:ablation``): CrowdNav++'s reward and the best
reward after each EvoNav stage, every one retrained and evaluated by the final-evaluation protocol.

Rows (:data:`ROWS`, key -> label): ``crowdnav`` CrowdNav++; ``stage1`` EvoNav (Stage I) = R1[0],
the best Stage I candidate; ``stage1_2`` EvoNav (Stage I+II) = R2[0], Stage II's best;
``full`` EvoNav (Full) = R3[0], Stage III's winner (``out/stage3/<s>/best/reward.py``).

Input: the protocol's tidy rows (:func:`evonav.rl.protocol.run_protocol`: one row per method x
setting x H x training seed, with ``run_key``) plus a ``row`` column naming the ablation row. Our
cells are the mean and sample std over training seeds at one H (``ablation.human_num``), in
percent like the paper; each cell lists the run keys it was computed from. A row without runs
shows as missing with its reason, never as zero. A row trained at another budget than the final
one (``final_eval.train_steps``) carries it in its ``row_label`` (:mod:`evonav.report.budget_labels`).
Pure functions on DataFrames; the stage is
:mod:`evonav.stages.ablation`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import pandas as pd

from evonav.report.budget_labels import budget_line, row_label
from evonav.report.figures import markdown_table, mean_std, save_figure

#: Ablation rows in the paper's order: key -> label (the labels of Table 2).
ROWS: dict[str, str] = {"crowdnav": "CrowdNav++", "stage1": "EvoNav (Stage I)",
                        "stage1_2": "EvoNav (Stage I+II)", "full": "EvoNav (Full)"}
METRICS = ("SR", "CR", "TR")
PAPER_VALUES = Path(__file__).with_name("paper_ablation.csv")
#: Columns of the long table (``ablation.csv``).
LONG_COLUMNS = ("setting", "row", "label", "row_label", "metric", "ours", "ours_std", "n_seeds",
                "n_failed", "H", "train_steps", "episodes", "paper", "paper_std", "status",
                "reason", "reward_digest", "run_keys", "source")


def load_paper_values(path: str | Path = PAPER_VALUES) -> pd.DataFrame:
    """Table 2 as printed: setting, row (label), SR, SR_std, CR, CR_std, TR, TR_std (percent)."""
    return pd.read_csv(path, comment="#")


def build_long(tidy: pd.DataFrame, paper: pd.DataFrame, human_num: int, settings: list[str],
               rows: list[str], missing: Mapping[tuple[str, str], str] | None = None,
               source: str = "tidy.csv", final_steps: int | None = None) -> pd.DataFrame:
    """One row per setting x ablation row x metric (:data:`LONG_COLUMNS`), ours beside the paper's.

    ``tidy`` must have the protocol's columns plus ``row``; ``missing`` maps (setting, row) to
    the reason a row has no runs (e.g. a search stage's output is absent); ``final_steps``: the
    stated final budget (env-steps per training; a row trained otherwise says so in
    ``row_label``; None = no labels)."""
    missing = dict(missing or {})
    pv = {(r["setting"], r["row"]): r for _, r in paper.iterrows()}
    out = []
    t = tidy[tidy["H"] == human_num] if len(tidy) else tidy
    for setting in settings:
        for key in rows:
            label = ROWS[key]
            g = t[(t["setting"] == setting) & (t["row"] == key)] if len(t) else t
            p = pv.get((setting, label))
            reason = ""
            if not len(g):
                reason = missing.get((setting, key)) or (
                    f"no run at H={human_num}" if len(tidy) else "no runs")
            steps = sorted({int(x) for x in g["train_steps"].dropna()}) if "train_steps" in g else []
            eps = sorted({int(x) for x in g["episodes"].dropna()}) if "episodes" in g else []
            shown = row_label(label, steps, final_steps)
            for m in METRICS:
                v = g[m].to_numpy(dtype=float) * 100.0 if len(g) else np.array([])
                fin = v[np.isfinite(v)]
                out.append({
                    "setting": setting, "row": key, "label": label, "row_label": shown,
                    "metric": m, "train_steps": ";".join(map(str, steps)),
                    "episodes": ";".join(map(str, eps)),
                    "ours": float(fin.mean()) if fin.size else math.nan,
                    "ours_std": float(fin.std(ddof=1)) if fin.size > 1 else math.nan,
                    "n_seeds": int(g["train_seed"].nunique()) if len(g) else 0,
                    "n_failed": int((~g["ok"].astype(bool)).sum()) if len(g) else 0,
                    "H": int(human_num),
                    "paper": float(p[m]) if p is not None else math.nan,
                    "paper_std": float(p[f"{m}_std"]) if p is not None else math.nan,
                    "status": "ok" if len(g) else "missing", "reason": reason,
                    "reward_digest": ",".join(sorted(set(g["reward_digest"].astype(str)))) if len(g) else "",
                    "run_keys": ",".join(sorted(set(g["run_key"].astype(str)))) if len(g) else "",
                    "source": source if len(g) else "",
                })
    return pd.DataFrame(out, columns=list(LONG_COLUMNS))


def wide_text(long: pd.DataFrame) -> pd.DataFrame:
    """Display table: one row per setting x ablation row; each metric ``ours ± std (paper p)``."""
    out = []
    for (setting, label), g in long.groupby(["setting", "label"], sort=False):
        shown = g["row_label"].iloc[0] if "row_label" in g else label
        row: dict[str, Any] = {"setting": setting, "method": shown}
        for _, r in g.iterrows():
            ours = "missing" if r["status"] == "missing" else mean_std(r["ours"], r["ours_std"])
            row[r["metric"]] = f"{ours} ({mean_std(r['paper'], r['paper_std'])})"
        row["seeds"] = int(g["n_seeds"].iloc[0])
        row["note"] = g["reason"].iloc[0] or (f"{int(g['n_failed'].iloc[0])} failed trainings"
                                              if int(g["n_failed"].iloc[0]) else "")
        out.append(row)
    return pd.DataFrame(out)


def to_markdown(wide: pd.DataFrame, human_num: int, budget: str = "") -> str:
    """The display table with its head; ``budget``: the budget sentence (:func:`budget_text`)."""
    head = (f"Stage ablation at H = {human_num}: ours (mean ± std over fresh training seeds, "
            f"held-out test manifest; SR CR TR in %) and, in brackets, the paper's Table 2 "
            f"(tab:ablation; the paper gives it for one setting, placed beside w/ random)."
            + (f" {budget}" if budget else "") + "\n\n")
    return head + markdown_table(wide) + "\n"


def to_latex(long: pd.DataFrame, human_num: int) -> str:
    """The paper's layout (Method | SR CR TR), ours with the paper's value in grey beneath."""
    lines = [r"\begin{tabular}{l|ccc}", r"\toprule",
             r"\textbf{Method} & \textbf{SR}$\uparrow$ & \textbf{CR}$\downarrow$ & "
             r"\textbf{TR}$\downarrow$ \\", r"\midrule"]
    for setting, gs in long.groupby("setting", sort=False):
        lines.append(rf"\multicolumn{{4}}{{l}}{{\textit{{{setting.replace('_', ' ')}}} (H = {human_num})}} \\")
        for label, g in gs.groupby("label", sort=False):
            r = g.set_index("metric")
            ours = ["--" if r.loc[m, "status"] == "missing" else
                    mean_std(r.loc[m, "ours"], r.loc[m, "ours_std"], pm=r"$\pm$") for m in METRICS]
            paper = [mean_std(r.loc[m, "paper"], r.loc[m, "paper_std"], pm=r"$\pm$") for m in METRICS]
            shown = str(r["row_label"].iloc[0]) if "row_label" in r else label
            lines.append(f"{shown} & " + " & ".join(ours) + r" \\")
            lines.append(r"\textcolor{gray}{paper} & " + " & ".join(
                rf"\textcolor{{gray}}{{{p}}}" for p in paper) + r" \\")
        lines.append(r"\midrule")
    lines[-1] = r"\bottomrule"
    lines.append(r"\end{tabular}")
    return "\n".join(lines) + "\n"


def budget_text(long: pd.DataFrame, final_steps: int | None) -> str:
    """The budget sentence of the table's head (final budget, E of the rows)."""
    eps = [int(e) for v in long["episodes"].dropna().astype(str) for e in v.split(";") if e]
    return budget_line(final_steps, eps)


def plot_bars(long: pd.DataFrame, path: str | Path) -> Path:
    """SR / CR / TR bars per ablation row (error bars: std over training seeds), the paper's
    value as a black diamond; one row of panels per setting."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    settings = list(dict.fromkeys(long["setting"])) or ["random"]
    fig, axes = plt.subplots(len(settings), 3, figsize=(11, 3.4 * len(settings)), squeeze=False)
    for i, s in enumerate(settings):
        d = long[long["setting"] == s]
        labels = list(dict.fromkeys(d["label"]))
        x = np.arange(len(labels))
        for j, m in enumerate(METRICS):
            ax = axes[i][j]
            g = d[d["metric"] == m].set_index("label").reindex(labels)
            ax.bar(x, g["ours"].to_numpy(float), 0.6, yerr=g["ours_std"].to_numpy(float),
                   capsize=3, color=[f"C{k}" for k in range(len(labels))], label="ours")
            ax.scatter(x, g["paper"].to_numpy(float), marker="D", color="k", zorder=3,
                       label="paper (Table 2)")
            for k, st in enumerate(g["status"]):
                if st == "missing":
                    ax.text(x[k], 2, "missing", ha="center", rotation=90, fontsize=8)
            ax.set_xticks(x, [lab.replace("EvoNav ", "EvoNav\n") for lab in labels], fontsize=7)
            ax.set_title(f"{m} (%) — {s}  (H={int(d['H'].iloc[0])})")
            ax.set_ylim(0, 100)
            ax.grid(axis="y", alpha=0.3)
            if j == 0:
                ax.legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path)


def headline(long: pd.DataFrame) -> dict[str, Any]:
    """``<row>.<setting>.<metric>`` (ours, percent) for ``dvc metrics show``; the paired
    difference of each EvoNav row to CrowdNav++ in SR; missing rows listed by name."""
    out: dict[str, Any] = {}
    ok = long[long["status"] == "ok"]
    for _, r in ok.iterrows():
        if math.isfinite(r["ours"]):
            out[f"{r['row']}.{r['setting']}.{r['metric']}"] = round(float(r["ours"]), 3)
    for s, g in ok[ok["metric"] == "SR"].groupby("setting"):
        base = g[g["row"] == "crowdnav"]["ours"]
        if len(base):
            for _, r in g[g["row"] != "crowdnav"].iterrows():
                out[f"{r['row']}.{s}.SR_minus_crowdnav"] = round(float(r["ours"] - base.iloc[0]), 3)
    out["missing_rows"] = sorted({f"{r['row']}.{r['setting']}" for _, r in
                                  long[long["status"] == "missing"].iterrows()})
    return out


__all__ = ["ROWS", "METRICS", "PAPER_VALUES", "LONG_COLUMNS", "load_paper_values", "build_long",
           "wide_text", "to_markdown", "to_latex", "plot_bars", "headline"]
