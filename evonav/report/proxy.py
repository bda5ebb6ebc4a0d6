"""Proxy-consistency statistics (paper Sec. 4.4 "Proxy Consistency Validation"; appendix
"Proxy Consistency Hypothesis Parameters": Spearman rho_12, rho_23 > 0.5 indicates effective proxy
guidance).

The input is a *pairs* table (:data:`PAIR_COLUMNS`): one row per candidate and fidelity pair,
``x`` the candidate's outcome at the cheaper fidelity and ``y`` at the more expensive one, each with
where it came from. ``pair`` is ``"12"`` (Stage I Score1 vs the Stage II outcome) or ``"23"``
(Stage II outcome vs Stage III outcome); ``kind`` is ``"unrefined"`` (the same code measured at
each fidelity) or ``"as_refined"`` (each lineage as the refinement carried it).

Statistics per (kind, pair), all over candidates:

* ``spearman``: :func:`scipy.stats.spearmanr` of x and y (NaN with fewer than 2 candidates or a
  constant column), with a 95 % percentile interval from a seeded paired bootstrap of candidates
  (:func:`bootstrap_spearman`; resamples with a constant column have no rho and are dropped, their
  count is reported; no interval with fewer than 3 candidates);
* ``top<k>`` for k = 1..K: top-k preservation = |top-k by x  ∩  top-k by y| / k, the fraction
  of the k best candidates at the cheaper fidelity that are also among the k best at the more
  expensive one; ties at the k-th place are broken uniformly at random (the expectation is computed
  exactly, :func:`top_k_membership`), so tied outcomes score chance, not an arbitrary order; NaN
  when k > n. Random orderings give k / n (reported as ``chance``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import pandas as pd

from evonav.report.figures import markdown_table, save_figure

PAIR_COLUMNS = ("kind", "pair", "candidate", "x", "y", "x_what", "y_what", "x_source",
                "y_source")
STAT_COLUMNS = ("kind", "pair", "statistic", "value", "lo", "hi", "n", "chance",
                "boot_valid", "paper_expectation", "note")
#: The paper's expectation (appendix "Proxy Consistency Hypothesis Parameters").
PAPER_EXPECTATION = "> 0.5 (paper appendix, Proxy Consistency Hypothesis Parameters)"
KINDS = ("unrefined", "as_refined")
PAIRS = {"12": ("Stage I (Score1)", "Stage II"), "23": ("Stage II", "Stage III")}


def spearman(x: Sequence[float], y: Sequence[float]) -> float:
    """Spearman's rho of paired samples (NaN for n < 2 or a constant sample)."""
    from scipy import stats

    x, y = np.asarray(x, float), np.asarray(y, float)
    if x.size < 2 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return math.nan
    return float(stats.spearmanr(x, y).statistic)


def bootstrap_spearman(x: Sequence[float], y: Sequence[float], n_resamples: int = 2000,
                       seed: int = 0, confidence: float = 0.95) -> tuple[float, float, int]:
    """``(lo, hi, valid)``: percentile interval of rho over ``n_resamples`` paired resamples of
    the candidates (numpy ``default_rng(seed)``), ``valid`` = resamples with a defined rho."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    n = x.size
    if n < 3:
        return math.nan, math.nan, 0
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n, size=(int(n_resamples), n))
    rhos = np.array([spearman(x[i], y[i]) for i in idx])
    rhos = rhos[np.isfinite(rhos)]
    if not rhos.size:
        return math.nan, math.nan, 0
    a = (1 - confidence) / 2 * 100
    lo, hi = np.percentile(rhos, [a, 100 - a])
    return float(lo), float(hi), int(rhos.size)


def top_order(values: Sequence[float], ids: Sequence[str]) -> list[str]:
    """Ids best first (higher value first; ties by id; NaN last)."""
    key = [(-(v if math.isfinite(v) else -math.inf), str(i)) for v, i in zip(values, ids)]
    return [str(i) for _, i in sorted(key)]


def top_k_membership(values: Sequence[float], k: int) -> np.ndarray:
    """Probability that each candidate is in the top k when ties at the k-th place are broken
    uniformly at random (1 above the k-th value, (k - above) / tied at it, 0 below; NaN = worst)."""
    v = np.asarray([x if math.isfinite(x) else -math.inf for x in map(float, values)])
    kth = np.sort(v)[::-1][k - 1]
    above, tied = int((v > kth).sum()), int((v == kth).sum())
    return np.where(v > kth, 1.0, np.where(v == kth, (k - above) / tied, 0.0))


def top_k_preservation(x: Sequence[float], y: Sequence[float], ids: Sequence[str], k: int) -> float:
    """Expected |top-k by x ∩ top-k by y| / k, ties broken uniformly at random and independently
    at the two fidelities (without ties: the plain overlap fraction; with every value tied: the
    chance level k / n). NaN when k exceeds the number of candidates."""
    if k < 1 or k > len(ids):
        return math.nan
    return float((top_k_membership(x, k) * top_k_membership(y, k)).sum() / k)


def consistency_stats(pairs: pd.DataFrame, top_k: int = 3, n_resamples: int = 2000,
                      seed: int = 0) -> pd.DataFrame:
    """The statistics of every (kind, pair) in ``pairs`` (:data:`STAT_COLUMNS`)."""
    out = []
    for (kind, pair), g in pairs.groupby(["kind", "pair"], sort=False):
        x, y = g["x"].to_numpy(float), g["y"].to_numpy(float)
        ids = g["candidate"].astype(str).tolist()
        n = len(g)
        rho = spearman(x, y)
        lo, hi, valid = bootstrap_spearman(x, y, n_resamples, seed)
        tied = [w for w, v in (("cheaper", x), ("expensive", y)) if v.size and np.ptp(v) == 0]
        note = ("n < 3: no interval" if n < 3 else
                f"all candidates tied at the {' and '.join(tied)} fidelity: rho undefined" if tied
                else "")
        out.append({"kind": kind, "pair": pair, "statistic": "spearman", "value": rho,
                    "lo": lo, "hi": hi, "n": n, "chance": 0.0, "boot_valid": valid,
                    "paper_expectation": PAPER_EXPECTATION, "note": note})
        for k in range(1, int(top_k) + 1):
            out.append({"kind": kind, "pair": pair, "statistic": f"top{k}",
                        "value": top_k_preservation(x, y, ids, k), "lo": math.nan,
                        "hi": math.nan, "n": n, "chance": k / n if k <= n else math.nan,
                        "boot_valid": 0, "paper_expectation": "", "note":
                        "k > n" if k > n else ""})
    return pd.DataFrame(out, columns=list(STAT_COLUMNS))


def _f(v: float, d: int = 2) -> str:
    return "–" if not math.isfinite(v) else f"{v:.{d}f}"


def stats_wide(stats: pd.DataFrame) -> pd.DataFrame:
    """Display table: one row per kind x pair: rho [lo, hi], top-k (chance), n."""
    rows = []
    for (kind, pair), g in stats.groupby(["kind", "pair"], sort=False):
        s = g.set_index("statistic")
        a, b = PAIRS.get(pair, (pair, ""))
        row: dict[str, Any] = {"candidates": kind.replace("_", " "), "pair": f"rho{pair}: {a} vs {b}",
                               "n": int(s.loc["spearman", "n"])}
        r = s.loc["spearman"]
        row["Spearman rho [95 % bootstrap]"] = (f"{_f(r['value'])} [{_f(r['lo'])}, {_f(r['hi'])}]"
                                                + (f" ({r['note']})" if r["note"] else ""))
        for st in [i for i in s.index if i.startswith("top")]:
            row[st] = f"{_f(s.loc[st, 'value'])} (chance {_f(s.loc[st, 'chance'])})"
        row["paper"] = "rho > 0.5 expected"
        rows.append(row)
    return pd.DataFrame(rows)


def to_markdown(wide: pd.DataFrame, intro: str) -> str:
    return intro.rstrip() + "\n\n" + markdown_table(wide) + "\n"


def to_latex(stats: pd.DataFrame, top_k: int = 3) -> str:
    ks = [f"top{k}" for k in range(1, top_k + 1)]
    lines = [r"\begin{tabular}{ll|c|c" + "c" * len(ks) + "}", r"\toprule",
             r"Candidates & Pair & $n$ & Spearman $\rho$ [95\,\%] & "
             + " & ".join(f"top-{k[3:]}" for k in ks) + r" \\", r"\midrule"]
    for (kind, pair), g in stats.groupby(["kind", "pair"], sort=False):
        s = g.set_index("statistic")
        r = s.loc["spearman"]
        lines.append(f"{kind.replace('_', ' ')} & $\\rho_{{{pair}}}$ & {int(r['n'])} & "
                     f"{_f(r['value'])} [{_f(r['lo'])}, {_f(r['hi'])}] & "
                     + " & ".join(_f(s.loc[k, "value"]) for k in ks) + r" \\")
    lines += [r"\midrule", r"\multicolumn{" + str(4 + len(ks)) + r"}{l}{paper (appendix): "
              r"$\rho_{12}, \rho_{23} > 0.5$ expected} \\", r"\bottomrule", r"\end{tabular}"]
    return "\n".join(lines) + "\n"


def stage_values(pairs: pd.DataFrame, kind: str) -> dict[str, pd.Series]:
    """``{stage label: values indexed by candidate}`` for the distribution figure."""
    g12 = pairs[(pairs["kind"] == kind) & (pairs["pair"] == "12")]
    g23 = pairs[(pairs["kind"] == kind) & (pairs["pair"] == "23")]
    return {"Stage I\n(Score1)": g12.set_index("candidate")["x"],
            "Stage II\n(SR-CR)": (g12 if len(g12) else g23).set_index("candidate")["y" if len(g12) else "x"],
            "Stage III\n(SR-CR)": g23.set_index("candidate")["y"]}


def plot_distributions(pairs: pd.DataFrame, path: str | Path, title: str = "") -> Path:
    """Score distributions per stage: rows = kind (unrefined / as refined), columns = raw scale
    (Score1 and SR-CR both lie in [-1, 1]) and min-max normalised within each stage; violins
    with the candidates as points, one line per candidate across stages (unrefined)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = [k for k in KINDS if (pairs["kind"] == k).any()] or ["unrefined"]
    fig, axes = plt.subplots(len(kinds), 2, figsize=(10, 3.6 * len(kinds)), squeeze=False)
    for i, kind in enumerate(kinds):
        vals = stage_values(pairs, kind)
        for j, norm in enumerate((False, True)):
            ax = axes[i][j]
            series = []
            for s in vals.values():
                v = s.astype(float)
                if norm:
                    span = v.max() - v.min() if len(v) else 0.0
                    v = (v - v.min()) / span if span and math.isfinite(span) else v * 0 + 0.5
                series.append(v)
            data = [s.dropna().to_numpy() for s in series]
            pos = np.arange(1, len(data) + 1)
            ok = [k for k, d in enumerate(data) if d.size >= 2]
            if ok:
                ax.violinplot([data[k] for k in ok], positions=pos[ok], showmedians=True)
            rng = np.random.default_rng(0)
            for k, d in enumerate(data):
                ax.scatter(pos[k] + rng.uniform(-0.06, 0.06, d.size), d, s=14, color="k", zorder=3)
            if kind == "unrefined":
                cands = sorted(set().union(*[set(s.index) for s in series]))
                for c in cands:
                    ys = [s.get(c, np.nan) for s in series]
                    ax.plot(pos, ys, color="0.6", lw=0.7, zorder=2)
            ax.set_xticks(pos, list(vals))
            ax.set_ylim((-0.05, 1.05) if norm else (-1.05, 1.05))
            ax.set_ylabel("min-max normalised per stage" if norm else "score")
            ax.set_title(f"{kind.replace('_', ' ')}: " + ("normalised" if norm else "raw"))
            ax.grid(axis="y", alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, path)


def headline(stats: pd.DataFrame) -> dict[str, Any]:
    """``<kind>.rho<pair>`` (+ ``_lo`` / ``_hi``) and ``<kind>.top<k>_<pair>`` for ``dvc metrics``."""
    out: dict[str, Any] = {}
    for _, r in stats.iterrows():
        v = r["value"]
        if r["statistic"] == "spearman":
            base = f"{r['kind']}.rho{r['pair']}"
            out[base] = None if not math.isfinite(v) else round(float(v), 4)
            out[f"{base}_lo"] = None if not math.isfinite(r["lo"]) else round(float(r["lo"]), 4)
            out[f"{base}_hi"] = None if not math.isfinite(r["hi"]) else round(float(r["hi"]), 4)
            out[f"{base}_n"] = int(r["n"])
        else:
            out[f"{r['kind']}.{r['statistic']}_{r['pair']}"] = (None if not math.isfinite(v)
                                                                else round(float(v), 4))
    return out


# ------------------------------------------------------------------------------ pairs from runs
def _q(m: dict | None) -> float:
    m = m or {}
    if m.get("SR") is None or m.get("CR") is None:
        return math.nan
    return float(m["SR"]) - float(m["CR"])


def unrefined_pairs(m2: pd.DataFrame, m3: pd.DataFrame, r1_source: str) -> pd.DataFrame:
    """Pairs of the same (unrefined) code: ``12`` = Score1 vs q at Stage II fidelity, ``23`` = q
    at Stage II vs q at Stage III fidelity (``m2`` / ``m3``: :func:`evonav.search.fidelity.measure`
    tables, one row per candidate)."""
    a = m2.set_index("candidate")
    b = m3.set_index("candidate")
    rows = []
    for c in a.index:
        src2 = f"{a.loc[c, 'folder']} (seeds {a.loc[c, 'seeds']}, {a.loc[c, 'manifest']})"
        rows.append({"kind": "unrefined", "pair": "12", "candidate": c,
                     "x": float(a.loc[c, "score1"]), "y": float(a.loc[c, "q"]),
                     "x_what": "Score1", "y_what": "q=SR-CR stage2 fidelity",
                     "x_source": f"{r1_source}#{c}", "y_source": src2})
        if c in b.index:
            rows.append({"kind": "unrefined", "pair": "23", "candidate": c,
                         "x": float(a.loc[c, "q"]), "y": float(b.loc[c, "q"]),
                         "x_what": "q=SR-CR stage2 fidelity", "y_what": "q=SR-CR stage3 fidelity",
                         "x_source": src2,
                         "y_source": f"{b.loc[c, 'folder']} (seeds {b.loc[c, 'seeds']}, {b.loc[c, 'manifest']})"})
    return pd.DataFrame(rows, columns=list(PAIR_COLUMNS))


def _initial_parents(stage_dir: Path) -> list[str] | None:
    """The input candidate of each lineage (round 0's ``parents``), from ``rounds/g00/round.json``."""
    import json

    p = Path(stage_dir) / "rounds" / "g00" / "round.json"
    if not p.is_file():
        return None
    cands = json.loads(p.read_text())["candidates"]
    return [(c.get("parents") or [None])[0] for c in cands]


def lineage_best(history: pd.DataFrame) -> pd.DataFrame:
    """Per lineage of a stage's ``history.csv``: the best q over its rounds (failed versions count
    as q = -1, the failed-metrics value), the id of that version and the rounds seen."""
    h = history.copy()
    h["q_"] = pd.to_numeric(h["q"], errors="coerce")
    failed = h["failed"].astype(str).str.lower().isin(["true", "1"]) | h["q_"].isna()
    h.loc[failed, "q_"] = -1.0
    out = []
    for k, g in h.groupby("lineage", sort=True):
        best = g.loc[g["q_"].idxmax()]
        out.append({"lineage": int(k), "q": float(best["q_"]), "best_id": str(best["id"]),
                    "rounds": f"{int(g['round'].min())}-{int(g['round'].max())}"})
    return pd.DataFrame(out)


def as_refined_pairs(r1_path: Path, stage2_dir: Path, stage3_dir: Path) -> tuple[pd.DataFrame, list[str]]:
    """Pairs of the lineages as the refinement carried them, at zero extra training cost:
    ``12`` = Score1 of the Stage I candidate lineage k started from vs the best q of Stage II
    lineage k (``stage2_dir/history.csv``); ``23`` = Stage II's q of the candidate Stage III
    lineage j started from (R2[j], ``stage2_dir/population.json``) vs the best q of Stage III
    lineage j. Lineage k's input is read from round 0's parents (else: the k-th candidate of the
    input population, the order the stages load). Returns ``(pairs, notes)``; a missing file
    leaves its pairs out with a note."""
    import json

    notes: list[str] = []
    rows: list[dict[str, Any]] = []
    r1_path, stage2_dir, stage3_dir = Path(r1_path), Path(stage2_dir), Path(stage3_dir)
    if not r1_path.is_file():
        return pd.DataFrame(columns=list(PAIR_COLUMNS)), [f"no {r1_path}: no as-refined pairs"]
    r1 = json.loads(r1_path.read_text())["candidates"]
    by1 = {c["id"]: c for c in r1}
    h2 = stage2_dir / "history.csv"
    if h2.is_file():
        best2 = lineage_best(pd.read_csv(h2))
        par = _initial_parents(stage2_dir) or [r1[k]["id"] for k in range(len(best2)) if k < len(r1)]
        for _, b in best2.iterrows():
            k = int(b["lineage"])
            cid = par[k] if k < len(par) else None
            if cid not in by1:
                notes.append(f"stage2 lineage {k}: input {cid} not in {r1_path}")
                continue
            rows.append({"kind": "as_refined", "pair": "12", "candidate": cid,
                         "x": float(by1[cid]["score"]), "y": b["q"], "x_what": "Score1",
                         "y_what": "best q=SR-CR over the stage2 lineage",
                         "x_source": f"{r1_path}#{cid}",
                         "y_source": f"{h2} lineage {k} rounds {b['rounds']} (best {b['best_id']})"})
    else:
        notes.append(f"no {h2}: no as-refined rho12")
    p2, h3 = stage2_dir / "population.json", stage3_dir / "history.csv"
    if p2.is_file() and h3.is_file():
        r2 = json.loads(p2.read_text())["candidates"]
        by2 = {c["id"]: c for c in r2}
        best3 = lineage_best(pd.read_csv(h3))
        par = _initial_parents(stage3_dir) or [r2[k]["id"] for k in range(len(best3)) if k < len(r2)]
        for _, b in best3.iterrows():
            j = int(b["lineage"])
            cid = par[j] if j < len(par) else None
            if cid not in by2:
                notes.append(f"stage3 lineage {j}: input {cid} not in {p2}")
                continue
            rows.append({"kind": "as_refined", "pair": "23", "candidate": cid,
                         "x": _q(by2[cid].get("metrics")), "y": b["q"],
                         "x_what": "q=SR-CR of R2 candidate (stage2)",
                         "y_what": "best q=SR-CR over the stage3 lineage",
                         "x_source": f"{p2}#{cid}",
                         "y_source": f"{h3} lineage {j} rounds {b['rounds']} (best {b['best_id']})"})
    else:
        notes.append(f"no {p2} or {h3}: no as-refined rho23")
    return pd.DataFrame(rows, columns=list(PAIR_COLUMNS)), notes


__all__ = ["PAIR_COLUMNS", "STAT_COLUMNS", "PAPER_EXPECTATION", "spearman", "bootstrap_spearman",
           "top_order", "top_k_membership", "top_k_preservation", "consistency_stats", "stats_wide", "to_markdown",
           "to_latex", "stage_values", "plot_distributions", "headline", "unrefined_pairs",
           "lineage_best", "as_refined_pairs"]
