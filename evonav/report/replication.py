"""The search-level replication table: each reward-design method's spread over **search seeds**
(stage ``replication``: one training seed per search seed) beside the main table's spread over
**training seeds** (one search, ``final_eval.train_seeds``), same setting, same H, same held-out
protocol.

Inputs: ``out/replication/<method>/replication.csv`` (:mod:`evonav.stages.replication`) and the
main table's per-seed rows ``out/final_<method>/<setting>/tidy.csv``. Rates are fractions in the
files and percent in the table; a spread needs two values, else it is written n/a (never ± 0
from one value)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
import pandas as pd

#: Method keys in table order, with their row names.
LABELS = {"evonav": "EvoNav", "eureka": "Eureka", "card": "CARD"}

#: Rates of the table (fractions in the inputs).
RATES = ("SR", "CR", "TR")


def load_replication(paths: Iterable[Path]) -> pd.DataFrame:
    """Every search-seed row of the given ``replication.csv`` files (empty frame if none)."""
    frames = [pd.read_csv(p) for p in paths if Path(p).is_file()]
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def main_rows(root: Path, methods: Sequence[str], setting: str, human_num: int) -> pd.DataFrame:
    """The main table's per-training-seed rows of ``methods`` at ``human_num`` (trained runs)."""
    frames = []
    for m in methods:
        p = Path(root) / "out" / f"final_{m}" / setting / "tidy.csv"
        if not p.is_file():
            continue
        t = pd.read_csv(p)
        t = t[(t["method"] == m) & (t["setting"] == setting) & (t["H"] == human_num)
              & t["ok"].astype(bool)]
        frames.append(t)
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def _spread(v: np.ndarray) -> dict[str, Any]:
    v = v[np.isfinite(v)]
    return {"n": int(v.size), "mean": float(v.mean()) if v.size else math.nan,
            "std": float(v.std(ddof=1)) if v.size > 1 else math.nan,
            "min": float(v.min()) if v.size else math.nan,
            "max": float(v.max()) if v.size else math.nan}


def build_table(rep: pd.DataFrame, main: pd.DataFrame, methods: Sequence[str]) -> pd.DataFrame:
    """One row per method and rate: ``search_*`` over search seeds (n, mean, std, min, max),
    ``train_*`` over the main table's training seeds, ``std_ratio`` = search std / train std
    (NaN where either is undefined), ``search_failed`` = seeds without a trained winner."""
    rows = []
    for m in methods:
        r = rep[rep["method"] == m] if len(rep) else rep
        ok = r[r["status"] == "ok"] if len(r) else r
        t = main[main["method"] == m] if len(main) else main
        for rate in RATES:
            s = _spread(ok[rate].to_numpy(dtype=float) if rate in ok else np.array([]))
            tr = _spread(t[rate].to_numpy(dtype=float) if rate in t else np.array([]))
            ratio = (s["std"] / tr["std"] if np.isfinite(s["std"]) and np.isfinite(tr["std"])
                     and tr["std"] > 1e-9 else math.nan)
            rows.append({"method": m, "label": LABELS.get(m, m), "metric": rate,
                         **{f"search_{k}": v for k, v in s.items()},
                         **{f"train_{k}": v for k, v in tr.items()},
                         "std_ratio": ratio, "search_seeds": int(len(r)),
                         "search_failed": int(len(r) - len(ok)),
                         "search_seed_list": " ".join(str(int(x)) for x in r.get("search_seed", []))})
    return pd.DataFrame(rows)


def cell(mean: float, std: float, n: int) -> str:
    """``mean ± std (n)`` in percent; n/a for a missing mean, ``± n/a`` for a spread of one,
    ``(n, all equal)`` for values with no spread (never ``± 0``)."""
    if not np.isfinite(mean):
        return "n/a"
    if n > 1 and np.isfinite(std) and std < 1e-9:  # float residue of equal values
        return f"{100 * mean:.1f} (n={n}, all equal)"
    sd = f"{100 * std:.1f}" if np.isfinite(std) else "n/a"
    return f"{100 * mean:.1f} ± {sd} (n={n})"


def to_markdown(table: pd.DataFrame, setting: str, human_num: int,
                meta: Mapping[str, Any] | None = None) -> str:
    """The table as Markdown: per method, SR / CR / TR over search seeds beside over training
    seeds, and the search seeds that found no trained winner."""
    meta = dict(meta or {})
    lines = [f"Search-level replication ({setting}, H = {human_num}; percent, mean ± sample std "
             f"(n)). 'over search seeds': each search seed's winner retrained once (training "
             f"seed {meta.get('train_seed', '?')}); 'over training seeds': the main table's one "
             f"search, retrained with its fresh training seeds. Held-out test manifest, E = "
             f"{meta.get('episodes', '?')} per run.", "",
             "| method | metric | over search seeds | range | over training seeds (main table) | "
             "std ratio | seeds without a winner |",
             "|---|---|---|---|---|---|---|"]
    for _, r in table.iterrows():
        rng = (f"{100 * r['search_min']:.1f}-{100 * r['search_max']:.1f}"
               if np.isfinite(r["search_min"]) else "n/a")
        ratio = f"{r['std_ratio']:.2f}" if np.isfinite(r["std_ratio"]) else "n/a"
        lines.append(f"| {r['label']} | {r['metric']} | "
                     f"{cell(r['search_mean'], r['search_std'], int(r['search_n']))} | {rng} | "
                     f"{cell(r['train_mean'], r['train_std'], int(r['train_n']))} | {ratio} | "
                     f"{int(r['search_failed'])} of {int(r['search_seeds'])} |")
    return "\n".join(lines) + "\n"


def plot(rep: pd.DataFrame, main: pd.DataFrame, methods: Sequence[str], path: str | Path,
         metric: str = "SR") -> Path:
    """Dots: ``metric`` of every search seed's winner and of every main-table training seed,
    per method side by side."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.2, 3.2))
    for i, m in enumerate(methods):
        r = rep[(rep["method"] == m) & (rep["status"] == "ok")] if len(rep) else rep
        t = main[main["method"] == m] if len(main) else main
        for dx, vals, color, lab in ((-0.12, r.get(metric, pd.Series(dtype=float)), "C0",
                                      "over search seeds"),
                                     (0.12, t.get(metric, pd.Series(dtype=float)), "C1",
                                      "over training seeds (main table)")):
            v = 100 * np.asarray(vals, dtype=float)
            ax.scatter(np.full(v.size, i + dx), v, color=color, s=22,
                       label=lab if i == 0 else None)
    ax.set_xticks(range(len(methods)), [LABELS.get(m, m) for m in methods])
    ax.set_ylabel(f"{metric} (%)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
