"""The statistics of the fidelity sweep's table (``benchmarks/fidelity_sweep.py table``): per
fidelity, each reward's mean q over the recipe's seeds and its cost, the paired difference of two
fidelities' Spearman with the truth, and the spread of q across training seeds.

Units: q = SR - CR in [-1, 1]; CPU seconds; rows are outcome-store rows
(:data:`evonav.search.outcome_store.ROW_COLUMNS`), one per reward x recipe x seed.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))
from key_choice import spearman_rows  # noqa: E402


def fidelity_rows(rows: pd.DataFrame, cfg, digests: dict[str, str]) -> pd.DataFrame:
    """Per reward of ``digests`` ({name: digest}) with every seed of ``cfg`` in ``rows`` (the
    stored rows of ``cfg``'s recipe): mean q over those seeds and the CPU-s of them (training +
    evaluation)."""
    rows = rows[rows["seed"].isin(cfg.train_seeds)]
    out = []
    for name, d in digests.items():
        r = rows[rows["digest"] == d]
        if set(r["seed"]) != set(cfg.train_seeds):
            continue
        out.append({"reward": name, "q": float(r["q"].mean()), "SR": float(r["SR"].mean()),
                    "CR": float(r["CR"].mean()), "failed_seeds": int((~r["ok"].astype(bool)).sum()),
                    "cpu_s": float((r["train_cpu_s"] + r["eval_cpu_s"]).sum())})
    return pd.DataFrame(out, columns=["reward", "q", "SR", "CR", "failed_seeds", "cpu_s"])


def rho_diff_ci(x, base, truth, *, n_resamples: int = 2000, seed: int = 0
                ) -> tuple[float, float, float]:
    """``rho(x, truth) - rho(base, truth)`` over the same rewards (Spearman), with a seeded
    percentile bootstrap 95 % interval from resampling the rewards once for both (paired: a
    reward that is hard for both fidelities moves both rhos together); NaN where undefined."""
    x, b, t = (np.asarray(v, float) for v in (x, base, truth))
    n = t.size
    if n < 3 or np.ptp(x) == 0 or np.ptp(b) == 0 or np.ptp(t) == 0:
        return np.nan, np.nan, np.nan
    d = float(spearman_rows(x, t) - spearman_rows(b, t))
    idx = np.random.default_rng(seed).integers(0, n, size=(int(n_resamples), n))
    boot = spearman_rows(x[idx], t[idx]) - spearman_rows(b[idx], t[idx])
    boot = boot[np.isfinite(boot)]
    if not boot.size:
        return d, np.nan, np.nan
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return d, float(lo), float(hi)


def seed_noise(rows: pd.DataFrame, seeds) -> dict[str, float] | None:
    """The spread of q across training seeds at one recipe, from its stored per-seed rows (one
    per reward x seed): ``{"sd": pooled sd of q across seeds, "sd_eval": what independent
    episodes alone would give, "n": rewards}``, or None with fewer than two seeds or rewards.

    ``sd``: each reward's sample variance of q over its seeds, pooled over the rewards that have
    every seed (mean; each has ``S - 1`` degrees of freedom, S the same for all). Every seed of a
    recipe is evaluated on the same episodes (its manifest), so this is the noise of comparing two
    trainings on one manifest, the comparison a keep rule makes (``stage2/3.keep_seed_sd``,
    :mod:`evonav.search.paired`): it holds the training noise and how trained policies differ on
    the same scenarios, not the scenario draw. ``sd_eval``, for scale: the sd of q from E
    independent episodes, ``sqrt(mean((SR + CR - q**2) / E))`` (each episode scores +1 / -1 / 0).
    ``sd`` below ``sd_eval`` says the seeds agree more than independent draws would: they share
    the manifest's easy and hard scenarios."""
    seeds = list(seeds)
    if len(seeds) < 2:
        return None
    r = rows[rows["seed"].isin(seeds)]
    full = [g for _, g in r.groupby("digest") if set(g["seed"]) == set(seeds)]
    if len(full) < 2:
        return None
    var_q = float(np.mean([g["q"].var(ddof=1) for g in full]))
    var_e = float(np.mean([((g["SR"] + g["CR"] - g["q"] ** 2) / g["episodes"]).mean() for g in full]))
    return {"sd": float(np.sqrt(var_q)), "sd_eval": float(np.sqrt(var_e)), "n": len(full)}


__all__ = ["fidelity_rows", "rho_diff_ci", "seed_noise"]
