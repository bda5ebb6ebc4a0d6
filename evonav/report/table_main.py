"""The paper's main table (Table 1): every method in both settings, ours beside the paper's.

Our cells come only from recorded runs:

* SF / ORCA: ``out/baselines_classical/summary.csv`` (one deterministic evaluation on the
  ``test`` manifest; no training seeds, so no ± over seeds);
* learned rows (DS-RNN, CrowdNav++, EvoNav, and Eureka / CARD once their stages exist): every
  ``tidy.csv`` of a final-evaluation stage (:data:`TIDY_GLOBS`), summarised over training seeds
  with :func:`evonav.rl.protocol.summarize_protocol` (mean, sample std, 95 % t-interval).

Every learned row states its training budget: a row whose recorded ``train_steps`` differ from
the final budget (``final_eval.train_steps``) carries them in its label (``row_label``, built by
:mod:`evonav.report.budget_labels` from the runs and the config, e.g. ``DS-RNN (equal CPU = 100k
env-steps)``); the head states the final budget and E.

The paper's values are read from ``paper_table1.csv`` (it cites the table). A method or setting
without rows shows as missing (empty cells, ``status = missing``), never as zeros. Units follow the
paper: SR CR TR and ITR in percent, NT in s, PL and SD in m.
"""

from __future__ import annotations

import glob
import math
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
import pandas as pd

from evonav.report.budget_labels import (budget_line, budget_notes, row_label,
                                         stated_final_budget)
from evonav.report.figures import markdown_table, mean_std, save_figure
from evonav.sim.config import SETTINGS

METRICS = ("SR", "CR", "TR", "NT", "PL", "ITR", "SD")
#: Shown in percent (our tables store SR CR TR as fractions).
PERCENT = ("SR", "CR", "TR")
#: Row order and the label of each method in the paper's table.
ROWS = ("SF", "ORCA", "DS-RNN", "CrowdNav++", "Eureka", "CARD", "EvoNav")
CLASSICAL = {"social_force": "SF", "orca": "ORCA"}
SETTING_TITLES = {"random": "w/ random", "no_random": "w/o random"}
#: Where the final-evaluation stages write their tidy tables (relative to the repo root).
TIDY_GLOBS = ("out/baselines_learned/tidy.csv", "out/final_*/tidy.csv", "out/final_*/*/tidy.csv")
CLASSICAL_SUMMARY = "out/baselines_classical/summary.csv"
PAPER_VALUES = Path(__file__).with_name("paper_table1.csv")
#: Columns of the long table.
LONG_COLUMNS = ("setting", "method", "row_label", "metric", "ours", "ours_std", "ours_lo",
                "ours_hi", "n_seeds", "H", "train_steps", "episodes", "paper", "paper_std",
                "status", "source")


def load_paper_values(path: str | Path = PAPER_VALUES) -> pd.DataFrame:
    """The paper's Table 1 as a table (setting, method, <M>, <M>_std), paper units."""
    return pd.read_csv(path, comment="#")


def find_tidy(root: str | Path = ".", globs: Iterable[str] = TIDY_GLOBS) -> list[Path]:
    root = Path(root)
    found: list[Path] = []
    for g in globs:
        found.extend(Path(p) for p in sorted(glob.glob(str(root / g))))
    return list(dict.fromkeys(found))


def load_tidy(paths: Sequence[Path]) -> pd.DataFrame:
    """All tidy rows, with the file each came from (``tidy_file``)."""
    frames = []
    for p in paths:
        df = pd.read_csv(p)
        df["tidy_file"] = str(p)
        frames.append(df)
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def _scale(metric: str) -> float:
    return 100.0 if metric in PERCENT else 1.0


def _f(v: Any) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return math.nan
    return f


def _ints(g: pd.DataFrame, col: str) -> set[int]:
    return {int(v) for v in g[col].dropna()} if col in g else set()


def ours_cells(tidy: pd.DataFrame, classical: pd.DataFrame | None, human_num: int,
               classical_source: str = CLASSICAL_SUMMARY) -> dict[tuple[str, str], dict[str, Any]]:
    """``{(setting, row label): {metric: (mean, std, lo, hi), n_seeds, H, train_steps,
    episodes, source}}`` at H; ``train_steps`` / ``episodes``: the sets recorded in the runs
    (env-steps per training, test episodes; empty for the classical rows, which train nothing)."""
    from evonav.rl.protocol import summarize_protocol

    cells: dict[tuple[str, str], dict[str, Any]] = {}
    if classical is not None and len(classical):
        for _, r in classical[classical["H"] == human_num].iterrows():
            label = CLASSICAL.get(str(r["policy"]))
            if label is None:
                continue
            cells[(str(r["setting"]), label)] = {
                **{m: (_f(r[m]) * _scale(m), math.nan, math.nan, math.nan) for m in METRICS},
                "n_seeds": 0, "H": human_num, "train_steps": set(),
                "episodes": {int(r["episodes"])} if "episodes" in r and r["episodes"] == r["episodes"] else set(),
                "source": f"{classical_source} (policy={r['policy']}, {int(r['episodes'])} episodes)"}
    if len(tidy):
        t = tidy[tidy["H"] == human_num]
        for (setting, label), g in t.groupby(["setting", "label"]):
            s = summarize_protocol(g).iloc[0]
            files = sorted(set(g["tidy_file"])) if "tidy_file" in g else []
            cells[(str(setting), str(label))] = {
                **{m: tuple(_f(s[f"{m}{k}"]) * _scale(m) for k in ("", "_std", "_lo", "_hi"))
                   for m in METRICS},
                "n_seeds": int(s["n_seeds"]), "H": human_num,
                "train_steps": _ints(g, "train_steps"), "episodes": _ints(g, "episodes"),
                "source": "; ".join(files) + " runs " + ",".join(sorted(set(g["run_key"].astype(str))))}
    return cells


def build_long(cells: Mapping[tuple[str, str], Mapping[str, Any]], paper: pd.DataFrame,
               human_num: int, final_steps: int | None = None,
               notes: Mapping[str, str] | None = None) -> pd.DataFrame:
    """One row per setting x method x metric, ours beside the paper's (:data:`LONG_COLUMNS`).

    ``final_steps``: the stated final budget (env-steps per training; None = not stated, no
    budget labels); ``notes``: ``{row: budget_note}`` (:func:`~evonav.report.budget_labels.
    budget_notes`). ``row_label`` is the method with its budget where the runs' differs."""
    notes = dict(notes or {})
    rows = []
    pv = {(r["setting"], r["method"]): r for _, r in paper.iterrows()}
    for setting in SETTINGS:
        for label in ROWS:
            c = cells.get((setting, label))
            p = pv.get((setting, label))
            steps = sorted((c or {}).get("train_steps") or ())
            eps = sorted((c or {}).get("episodes") or ())
            shown = row_label(label, steps, final_steps, notes.get(label))
            for m in METRICS:
                mean, sd, lo, hi = c[m] if c else (math.nan,) * 4
                rows.append({"setting": setting, "method": label, "row_label": shown,
                             "metric": m, "train_steps": ";".join(map(str, steps)),
                             "episodes": ";".join(map(str, eps)),
                             "ours": mean, "ours_std": sd, "ours_lo": lo, "ours_hi": hi,
                             "n_seeds": c["n_seeds"] if c else np.nan, "H": human_num,
                             "paper": _f(p[m]) if p is not None else math.nan,
                             "paper_std": _f(p[f"{m}_std"]) if p is not None else math.nan,
                             "status": "ok" if c else "missing",
                             "source": c["source"] if c else ""})
    df = pd.DataFrame(rows, columns=list(LONG_COLUMNS))
    df["n_seeds"] = df["n_seeds"].astype("Int64")  # a count, empty (not 3.0 / NaN) where missing
    return df


def wide_text(long: pd.DataFrame) -> pd.DataFrame:
    """Display table: one row per setting x method (its ``row_label``: the budget where it
    departs from the final one), each metric ``ours ± std (paper p)``."""
    out = []
    for (setting, method), g in long.groupby(["setting", "method"], sort=False):
        shown = g["row_label"].iloc[0] if "row_label" in g else method
        row = {"setting": SETTING_TITLES.get(setting, setting), "method": shown}
        for _, r in g.iterrows():
            d = 2
            ours = "missing" if r["status"] == "missing" else mean_std(r["ours"], r["ours_std"], d)
            paper = mean_std(r["paper"], r["paper_std"], d)
            row[r["metric"]] = f"{ours} ({paper})"
        n = g["n_seeds"].iloc[0]
        row["seeds"] = ("" if g["status"].iloc[0] == "missing" else
                        "no training" if int(n) == 0 else int(n))
        out.append(row)
    return pd.DataFrame(out)


def to_markdown(wide: pd.DataFrame, human_num: int, budget: str = "") -> str:
    """The display table with its head; ``budget``: the budget sentence
    (:func:`~evonav.report.budget_labels.budget_line`)."""
    head = (f"Main table at H = {human_num}: ours (mean ± std over training seeds; SF/ORCA one "
            f"deterministic evaluation) and, in brackets, the paper's Table 1. SR CR TR ITR in %, "
            f"NT in s, PL SD in m." + (f" {budget}" if budget else "") + "\n\n")
    return head + markdown_table(wide) + "\n"


def to_latex(long: pd.DataFrame, human_num: int) -> str:
    """A LaTeX tabular in the paper's layout (ours; the paper's value in grey beneath)."""
    up, down = r"$\uparrow$", r"$\downarrow$"
    cols = " & ".join(r"\textbf{" + m + "}" + (up if m in ("SR", "SD") else down) for m in METRICS)
    lines = [r"\begin{tabular}{l|l|ccc|cccc}", r"\toprule", rf"& Method & {cols} \\", r"\midrule"]
    for setting in SETTINGS:
        g = long[long["setting"] == setting]
        lines.append(rf"\multicolumn{{9}}{{l}}{{\textit{{{SETTING_TITLES[setting]}}} (H = {human_num})}} \\")
        for method in ROWS:
            r = g[g["method"] == method].set_index("metric")
            shown = str(r["row_label"].iloc[0]) if "row_label" in r else method
            ours = ["--" if r.loc[m, "status"] == "missing" else
                    mean_std(r.loc[m, "ours"], r.loc[m, "ours_std"], 2).replace("±", r"$\pm$")
                    for m in METRICS]
            paper = [mean_std(r.loc[m, "paper"], r.loc[m, "paper_std"], 2).replace("±", r"$\pm$")
                     for m in METRICS]
            lines.append(f"& {shown} & " + " & ".join(ours) + r" \\")
            lines.append(r"& \textcolor{gray}{paper} & " + " & ".join(
                rf"\textcolor{{gray}}{{{p}}}" for p in paper) + r" \\")
        lines.append(r"\midrule")
    lines[-1] = r"\bottomrule"
    lines.append(r"\end{tabular}")
    return "\n".join(lines) + "\n"


def per_h_summary(tidy: pd.DataFrame, classical: pd.DataFrame | None) -> pd.DataFrame:
    """Every H: label, setting, H, SR/CR/TR mean and std (percent) for the figure."""
    from evonav.rl.protocol import summarize_protocol

    frames = []
    if len(tidy):
        s = summarize_protocol(tidy)
        frames.append(s[["label", "setting", "H"] + [f"{m}{k}" for m in PERCENT for k in ("", "_std")]])
    if classical is not None and len(classical):
        c = classical[classical["policy"].isin(list(CLASSICAL))].copy()
        c["label"] = c["policy"].map(CLASSICAL)
        for m in PERCENT:
            c[f"{m}_std"] = math.nan
        frames.append(c[["label", "setting", "H"] + [f"{m}{k}" for m in PERCENT for k in ("", "_std")]])
    if not frames:
        return pd.DataFrame()
    out = pd.concat(frames, ignore_index=True)
    for m in PERCENT:
        out[m] *= 100.0
        out[f"{m}_std"] *= 100.0
    return out


def plot_bars(per_h: pd.DataFrame, path: str | Path) -> Path:
    """SR / CR / TR bars per method, grouped by H, one row of panels per setting; error bars =
    std over training seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    settings = [s for s in SETTINGS if len(per_h) and (per_h["setting"] == s).any()] or ["random"]
    fig, axes = plt.subplots(len(settings), 3, figsize=(12, 3.2 * len(settings)), squeeze=False)
    for i, s in enumerate(settings):
        d = per_h[per_h["setting"] == s] if len(per_h) else per_h
        hs = sorted(d["H"].unique()) if len(d) else []
        labels = [r for r in ROWS if len(d) and (d["label"] == r).any()]
        w = 0.8 / max(1, len(labels))
        for j, m in enumerate(PERCENT):
            ax = axes[i][j]
            for k, lab in enumerate(labels):
                g = d[d["label"] == lab].set_index("H").reindex(hs)
                x = np.arange(len(hs)) + (k - (len(labels) - 1) / 2) * w
                ax.bar(x, g[m].to_numpy(float), w, yerr=g[f"{m}_std"].to_numpy(float),
                       label=lab, capsize=2, color=f"C{ROWS.index(lab)}")
            ax.set_xticks(np.arange(len(hs)), [f"H={h}" for h in hs])
            ax.set_title(f"{m} (%) — {SETTING_TITLES.get(s, s)}")
            ax.set_ylim(0, 100)
            ax.grid(axis="y", alpha=0.3)
            if j == 0:
                ax.legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path)


def stated_budget_line(long: pd.DataFrame, final_steps: int | None) -> str:
    """The budget sentence of the table's head from the final budget and the E of the learned
    rows (the classical rows' E is in their ``source``)."""
    learned = long[long["n_seeds"].fillna(0).astype(int) > 0]
    eps = [int(e) for v in learned["episodes"].dropna().astype(str) for e in v.split(";") if e]
    return budget_line(final_steps, eps)


def headline(long: pd.DataFrame) -> dict[str, Any]:
    """Flat ``<method>.<setting>.<metric>`` (ours, paper units) for ``dvc metrics show``; missing
    cells are left out."""
    out: dict[str, Any] = {}
    for _, r in long[(long["status"] == "ok") & long["metric"].isin(["SR", "CR", "TR"])].iterrows():
        if math.isfinite(r["ours"]):
            out[f"{r['method']}.{r['setting']}.{r['metric']}"] = round(float(r["ours"]), 3)
    out["missing_rows"] = sorted({f"{r['method']}.{r['setting']}" for _, r in
                                  long[long["status"] == "missing"].iterrows()})
    return out



def write_table(tidy: pd.DataFrame, classical: pd.DataFrame | None, params: Mapping[str, Any],
                files: Mapping[str, Path], note: str = "", paper: pd.DataFrame | None = None,
                source: Any = None) -> tuple[pd.DataFrame, pd.DataFrame, dict[str, Any]]:
    """Build the main table at ``table_main.human_num`` from final-evaluation rows and the
    classical summary, and write ``files``: ``csv`` (long), ``md`` (+ ``note``), ``tex``,
    ``per_h`` and ``figure``. ``paper``: the paper's values (default :data:`PAPER_VALUES`);
    ``source``: a function applied to every source cell (None = as built). Returns the long
    table, the wide text table and the headline metrics (with ``final_budget_env_steps``); the
    stage ``table_main`` and :mod:`evonav.report.snapshot_table` both write through here."""
    human_num = int((params.get("table_main") or {}).get("human_num", 20))
    final = stated_final_budget(params)
    long = build_long(ours_cells(tidy, classical, human_num),
                      load_paper_values() if paper is None else paper, human_num, final,
                      budget_notes(params))
    if source is not None:
        long["source"] = long["source"].map(source)
    wide = wide_text(long)
    long.to_csv(files["csv"], index=False)
    Path(files["md"]).write_text(to_markdown(wide, human_num, stated_budget_line(long, final)) + note)
    Path(files["tex"]).write_text(to_latex(long, human_num))
    per_h = per_h_summary(tidy, classical)
    per_h.to_csv(files["per_h"], index=False)
    plot_bars(per_h, files["figure"])
    metrics = headline(long)
    metrics["final_budget_env_steps"] = final
    return long, wide, metrics

__all__ = ["write_table", "ROWS", "METRICS", "TIDY_GLOBS", "load_paper_values", "find_tidy", "load_tidy",
           "ours_cells", "build_long", "wide_text", "to_markdown", "to_latex", "per_h_summary",
           "plot_bars", "stated_budget_line", "headline"]
