"""Out-of-sample choice of Stage I's rules key (issue 27, item 2): the key is chosen on the
selection half of the extended reward set (``reward_set.split_halves``) from that half's
Score1 and ground-truth outcomes only, and its Spearman with the outcome is then reported on the
held-out half.

The rule (:func:`choose_key`), on the selection half:

1. every key's Spearman rho of Score1 with the truth q, with a seeded bootstrap 95 % interval;
2. ``best`` = the key with the highest rho; the keys *tied* with it are those whose rho lies
   within best's interval (``rho >= best.lo``);
3. among the tied keys, prefer one that keeps the seed off the ceiling (some other reward of the
   set scores above the seed) and does not penalise a safety term per se (for every pair of
   :data:`SAFETY_PAIRS`, the reward with the safety term scores at least as high as the one
   without); the highest rho among those wins. If no tied key has both properties, ``best`` is
   chosen and the reason says which property failed.

The two properties read Score1 only (no outcome), of named anchor rewards wherever they fall in
the split; the outcomes of the held-out half never reach :func:`choose_key`
(:func:`oos_table` passes it the selection half alone).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np
import pandas as pd

#: (with a safety term, without it): Score1 must not rank the first below the second.
SAFETY_PAIRS = (("seed+safety_exp", "seed"), ("full_safe", "full_unsafe"))


def spearman_rows(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Spearman rho of each row of ``x`` with the same row of ``y`` (shape ``(..., n)`` ->
    ``(...)``): the Pearson correlation of ``scipy.stats.rankdata`` average ranks; NaN for a row
    with a constant side."""
    from scipy.stats import rankdata

    rx, ry = rankdata(x, axis=-1), rankdata(y, axis=-1)
    rx = rx - rx.mean(axis=-1, keepdims=True)
    ry = ry - ry.mean(axis=-1, keepdims=True)
    den = np.sqrt((rx ** 2).sum(axis=-1) * (ry ** 2).sum(axis=-1))
    num = (rx * ry).sum(axis=-1)
    return np.divide(num, den, out=np.full(np.shape(num), np.nan), where=den > 0)


def rho_ci(x, y, *, n_resamples: int = 2000, seed: int = 0) -> tuple[float, float, float]:
    """Spearman rho of paired samples with its seeded percentile bootstrap 95 % interval over the
    pairs; NaN where undefined (n < 2, a constant sample; no interval for n < 3).

    The same statistic and the same resamples as :func:`evonav.report.proxy.bootstrap_spearman`
    (numpy ``default_rng(seed).integers`` draws, resamples with a constant column dropped),
    vectorised over resamples: Spearman = Pearson correlation of ``scipy.stats.rankdata``
    average ranks."""
    from scipy.stats import spearmanr

    x, y = np.asarray(x, float), np.asarray(y, float)
    n = x.size
    if n < 2 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return np.nan, np.nan, np.nan
    rho = float(spearmanr(x, y).statistic)
    if n < 3:
        return rho, np.nan, np.nan
    idx = np.random.default_rng(seed).integers(0, n, size=(int(n_resamples), n))
    boot = spearman_rows(x[idx], y[idx])
    boot = boot[np.isfinite(boot)]
    if not boot.size:
        return rho, np.nan, np.nan
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return rho, float(lo), float(hi)


def key_properties(score: pd.DataFrame, key: str) -> dict[str, object]:
    """Score1 properties of ``key`` over the whole scored set (``score``: index reward, one
    column per key): the seed's Score1, ``headroom`` (best other reward's Score1 minus the
    seed's), ``seed_off_ceiling``, ``safety_not_penalised`` and the per-pair differences."""
    s = score[key]
    out: dict[str, object] = {"seed": float(s["seed"]) if "seed" in s else np.nan}
    others = s.drop("seed", errors="ignore")
    out["headroom"] = float(others.max() - s["seed"]) if "seed" in s and len(others) else np.nan
    out["seed_off_ceiling"] = bool(out["headroom"] > 0) if np.isfinite(out["headroom"]) else False
    diffs = {f"{a} - {b}": float(s[a] - s[b]) for a, b in SAFETY_PAIRS if a in s and b in s}
    out["safety_diffs"] = diffs
    out["safety_not_penalised"] = bool(diffs) and all(d >= 0 for d in diffs.values())
    return out


@dataclass
class KeyChoice:
    key: str
    best: str
    tied: tuple[str, ...]
    reason: str
    selection: dict[str, tuple[float, float, float]] = field(default_factory=dict)


def choose_key(score_sel: pd.DataFrame, q_sel: pd.Series, keys: Sequence[str],
               props: Mapping[str, Mapping[str, object]], *, n_resamples: int = 2000,
               seed: int = 0) -> KeyChoice:
    """The rule of the module docstring. ``score_sel``: Score1 of the selection half (index
    reward, a column per key); ``q_sel``: the truth q of the same rewards (index reward);
    ``props``: :func:`key_properties` per key."""
    common = [r for r in score_sel.index if r in q_sel.index and np.isfinite(q_sel[r])]
    y = q_sel[common].to_numpy(float)
    sel = {k: rho_ci(score_sel.loc[common, k].to_numpy(float), y, n_resamples=n_resamples,
                     seed=seed) for k in keys}
    defined = [k for k in keys if np.isfinite(sel[k][0])]
    if not defined:
        raise ValueError("no key has a defined Spearman on the selection half")
    best = max(defined, key=lambda k: (sel[k][0], -list(keys).index(k)))
    lo = sel[best][1] if np.isfinite(sel[best][1]) else sel[best][0]
    tied = tuple(k for k in defined if sel[k][0] >= lo)
    good = [k for k in tied if props[k]["seed_off_ceiling"] and props[k]["safety_not_penalised"]]
    if good:
        key = max(good, key=lambda k: (sel[k][0], -list(keys).index(k)))
        b = sel[best]
        ci = f"[{b[1]:.2f}, {b[2]:.2f}]" if np.isfinite(b[1]) else "[no interval]"
        why = (f"{key}: within the interval of the best ({best}, rho {b[0]:.2f} {ci}) and the "
               f"best of the {len(good)} tied key(s) that keep the seed off the ceiling and do "
               f"not penalise a safety term")
        if key == best:
            why = (f"{key}: the highest rho on the selection half, and it keeps the seed off the "
                   f"ceiling and does not penalise a safety term")
    else:
        key = best
        lacks = sorted({p for k in tied for p in ("seed_off_ceiling", "safety_not_penalised")
                        if not props[k][p]})
        why = (f"{key}: the highest rho on the selection half; none of the {len(tied)} key(s) "
               f"within its interval has both preferred properties (failing: {', '.join(lacks)})")
    return KeyChoice(key, best, tied, why, sel)


def oos_table(score: pd.DataFrame, q: pd.Series, split: Mapping[str, Sequence[str]],
              keys: Sequence[str], *, n_resamples: int = 2000, seed: int = 0
              ) -> tuple[pd.DataFrame, KeyChoice]:
    """Choose on ``split["selection"]``, report on ``split["heldout"]``.

    ``score``: Score1 (index reward, a column per key) of the whole set; ``q``: the truth q per
    reward (rewards without a measured truth are left out). Returns one row per key (selection
    rho with interval, held-out rho with interval, the Score1 properties, chosen / tied marks)
    and the choice."""
    props = {k: key_properties(score, k) for k in keys}
    sel = [r for r in split["selection"] if r in score.index]
    held = [r for r in split["heldout"] if r in score.index and r in q.index and np.isfinite(q[r])]
    q_sel = q[[r for r in sel if r in q.index]]  # the held-out outcomes stay here
    choice = choose_key(score.loc[sel], q_sel, keys, props, n_resamples=n_resamples, seed=seed)
    rows = []
    for k in keys:
        h = (rho_ci(score.loc[held, k].to_numpy(float), q[held].to_numpy(float),
                    n_resamples=n_resamples, seed=seed) if len(held) >= 3 else (np.nan,) * 3)
        s = choice.selection[k]
        rows.append({"key": k, "selection rho": s[0], "sel lo": s[1], "sel hi": s[2],
                     "held-out rho": h[0], "held lo": h[1], "held hi": h[2],
                     "n_sel": int(q_sel.notna().sum()), "n_held": len(held),
                     "seed Score1": props[k]["seed"], "headroom": props[k]["headroom"],
                     "seed off ceiling": props[k]["seed_off_ceiling"],
                     "safety not penalised": props[k]["safety_not_penalised"],
                     "tied with best": k in choice.tied, "chosen": k == choice.key})
    return pd.DataFrame(rows), choice


__all__ = ["SAFETY_PAIRS", "KeyChoice", "choose_key", "key_properties", "oos_table", "rho_ci"]
