"""Statistics for comparing methods on the held-out test scenarios (issue 26, item 3).

**Paired difference of a rate** (:func:`paired_rate_diff`). Two methods A, B evaluated on the same
test scenarios give per-episode outcomes ``x[seed, scenario]`` in {0, 1} (success, collision or
timeout), one row per training seed of that method. The statistic is the difference of the mean
rates, ``mean(x_A) - mean(x_B)``. Its 95 % interval is a percentile bootstrap that resamples

* the scenarios with replacement, **the same draw for both methods** (the pairing: a hard
  scenario is hard for both), and
* each method's training seeds with replacement, **within that method** (stratified: a method's
  seeds are its own trainings; seed 1000 of A has nothing to do with seed 1000 of B), with each
  seed's deviation from the method's mean scaled by sqrt(S / (S - 1)) so the few seeds' spread
  is not shrunk by the resampling (a third at S = 3).

Calibration, measured in ``tests/test_report_stats.py`` (3 seeds, 100 scenarios, two identical
methods): with a training-seed effect of 8 pts SD the p-value is about uniform (rejects 1-11 %
at 0.05); without seed effects the two-way resampling counts the episode noise twice and is
conservative (Owen 2007, "pigeonhole bootstrap"). With 3 seeds nothing can pin the seed
variance down well: treat p near 0.05 as borderline.

The p-value is two-sided and comes from the same bootstrap: twice the smaller share of the
resampled differences on either side of 0 (add-one), the smallest alpha at which the percentile
interval excludes 0, so "the 95 % interval excludes 0" and "p < 0.05" agree.
:func:`sign_flip_p` gives the exact (or Monte-Carlo) sign-flip test on the
per-scenario differences as a second reading: it is conditional on the trained policies (it sees
no seed-to-seed variation), so it answers "do these trained policies differ on these scenarios",
not "do the methods differ"; with real seed effects it rejects far too often for the latter.

**Unpaired, from counts** (:func:`unpaired_rate_diff`): when only per-seed rates and episode
counts are at hand (the committed snapshots keep no per-episode tables), each seed's ``k`` of
``n`` is resampled as ``n`` 0/1 episodes (binomial) after resampling seeds within method. It
ignores the pairing and is therefore wider than the paired interval would be.

**Aggregate view** (:func:`iqm`, :func:`stratified_bootstrap`): the interquartile mean and
stratified-bootstrap intervals of Agarwal et al. (2021) (``rliable``): runs are resampled with
replacement within each task. ``rliable`` itself does not import in this environment (its
``arch`` dependency fails against pandas 3), so this is the same computation on numpy / scipy
(``scipy.stats.trim_mean``).

**Degenerate intervals** are never shown as "± 0": an interval whose bootstrap distribution has
no spread carries ``degenerate=True`` and :func:`format_interval` writes ``n/a (all N episodes
identical)`` (or ``... identical within each method``).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import numpy as np
from scipy.stats import trim_mean

DEFAULT_REPS = 10_000


@dataclass(frozen=True)
class Interval:
    """A point estimate with its percentile interval. ``degenerate``: the bootstrap
    distribution had no spread; ``why``: the words for it; ``n``: episodes behind it."""

    estimate: float
    lo: float
    hi: float
    level: float = 0.95
    degenerate: bool = False
    why: str = ""
    n: int = 0

    def excludes(self, value: float = 0.0) -> bool:
        """The interval lies strictly on one side of ``value`` (a degenerate one never counts
        as evidence unless its whole distribution sits away from ``value``)."""
        return self.lo > value or self.hi < value


@dataclass(frozen=True)
class Comparison:
    """A paired (or unpaired) difference A - B: its interval, the two-sided p-value, how the
    p-value was computed, and the two rates."""

    diff: Interval
    p: float
    p_method: str
    rate_a: float
    rate_b: float
    n_scenarios: int
    seeds_a: int
    seeds_b: int
    paired: bool = True
    p_sign_flip: float | None = None


def _rng(seed: int | np.random.Generator | None) -> np.random.Generator:
    return seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)


def _weights(rng: np.random.Generator, reps: int, n: int) -> np.ndarray:
    """Resampling with replacement as weights: ``(reps, n)`` multinomial counts / n."""
    return rng.multinomial(n, np.full(n, 1.0 / n), size=reps) / n


def _interval(est: float, boot: np.ndarray, level: float, n: int, why: str | None) -> Interval:
    """``why``: None when the data can vary under resampling, else the words for why they
    cannot (then the interval is degenerate, whatever float rounding did to ``boot``)."""
    a = (1.0 - level) / 2.0
    lo, hi = (float(v) for v in np.quantile(boot, [a, 1.0 - a]))
    if why is not None:
        lo = hi = est
    return Interval(est, lo, hi, level, why is not None, why or "", n)


def _matrix(x: np.ndarray | Sequence[Sequence[float]]) -> np.ndarray:
    m = np.asarray(x, dtype=float)
    if m.ndim == 1:
        m = m[None, :]
    if m.ndim != 2 or m.size == 0 or not np.isfinite(m).all():
        raise ValueError("outcomes must be a non-empty finite (seeds, scenarios) array")
    return m


def _degenerate_words(a: np.ndarray, b: np.ndarray) -> str | None:
    """Why resampling cannot move A - B (every outcome of each method the same), or None."""
    if np.ptp(a) != 0.0 or np.ptp(b) != 0.0:
        return None
    n = a.size + b.size
    if a.flat[0] == b.flat[0]:
        return f"all {n} episodes identical"
    return f"all {n} episodes identical within each method"


def paired_rate_diff(a: np.ndarray | Sequence[Sequence[float]],
                     b: np.ndarray | Sequence[Sequence[float]], *, reps: int = DEFAULT_REPS,
                     level: float = 0.95, seed: int | np.random.Generator | None = 0
                     ) -> Comparison:
    """A - B of the mean rate, for outcomes ``a[seed_a, scenario]`` and ``b[seed_b, scenario]``
    whose columns are the same scenarios in the same order (see the module docstring)."""
    xa, xb = _matrix(a), _matrix(b)
    if xa.shape[1] != xb.shape[1]:
        raise ValueError(f"a and b must cover the same scenarios, got {xa.shape[1]} and "
                         f"{xb.shape[1]} columns")
    rng = _rng(seed)
    n = xa.shape[1]
    ya, yb = _inflate_seeds(xa), _inflate_seeds(xb)
    ws = _weights(rng, reps, n)
    wa = _weights(rng, reps, xa.shape[0])
    wb = _weights(rng, reps, xb.shape[0])
    boot = (np.einsum("ri,ij,rj->r", wa, ya, ws) - np.einsum("ri,ij,rj->r", wb, yb, ws))
    est = float(xa.mean() - xb.mean())
    iv = _interval(est, boot, level, xa.size + xb.size, _degenerate_words(xa, xb))
    p = _percentile_p(boot, est)
    d = xa.mean(axis=0) - xb.mean(axis=0)
    return Comparison(iv, p, "paired bootstrap (scenarios paired, seeds within method), "
                      "percentile p, two-sided", float(xa.mean()), float(xb.mean()), n,
                      xa.shape[0], xb.shape[0], True, sign_flip_p(d, seed=rng))


def _inflate_seeds(x: np.ndarray) -> np.ndarray:
    """``x`` with each seed's deviation from the grand mean scaled by sqrt(S / (S - 1)), so that
    resampling S seeds with replacement has the unbiased seed variance (the plain bootstrap of a
    mean of S values shrinks it by (S - 1) / S: a third at S = 3)."""
    s = x.shape[0]
    if s < 2:
        return x
    row = x.mean(axis=1, keepdims=True)
    return x + (math.sqrt(s / (s - 1)) - 1.0) * (row - x.mean())


def _percentile_p(boot: np.ndarray, est: float) -> float:
    """Two-sided percentile-bootstrap p-value of "the difference is 0": twice the smaller share
    of the bootstrap distribution on either side of 0 (add-one, capped at 1). It is the
    smallest alpha whose (1 - alpha) percentile interval excludes 0, so "the 95 % interval
    excludes 0" and "p < 0.05" agree (up to quantile interpolation)."""
    if est == 0.0 and np.ptp(boot) == 0.0:
        return 1.0
    r = len(boot)
    tail = min(int((boot <= 0.0).sum()), int((boot >= 0.0).sum()))
    return float(min(1.0, 2.0 * (1 + tail) / (r + 1)))


def sign_flip_p(d: Sequence[float] | np.ndarray, *, reps: int = DEFAULT_REPS, exact_max: int = 16,
                seed: int | np.random.Generator | None = 0) -> float:
    """Two-sided sign-flip (paired permutation) p-value of mean(``d``) = 0: exact over all
    2^n sign patterns when n <= ``exact_max``, else Monte-Carlo with add-one."""
    d = np.asarray(d, dtype=float)
    obs = abs(d.mean())
    if obs == 0.0:
        return 1.0
    n = len(d)
    tol = 1e-12 * max(1.0, float(np.abs(d).max()))
    if n <= exact_max:
        signs = np.array(list(itertools.product((1.0, -1.0), repeat=n)))
        return float(np.mean(np.abs(signs @ d / n) >= obs - tol))
    signs = _rng(seed).choice((1.0, -1.0), size=(reps, n))
    return float((1 + (np.abs(signs @ d / n) >= obs - tol).sum()) / (reps + 1))


def unpaired_rate_diff(counts_a: Sequence[tuple[int, int]], counts_b: Sequence[tuple[int, int]],
                       *, reps: int = DEFAULT_REPS, level: float = 0.95,
                       seed: int | np.random.Generator | None = 0) -> Comparison:
    """A - B of the mean rate from per-seed ``(successes k, episodes n)`` only (no pairing):
    seeds resampled within method, then each seed's n episodes as Binomial(n, k / n) / n."""
    rng = _rng(seed)

    def boot_rates(counts: Sequence[tuple[int, int]]) -> tuple[np.ndarray, float, np.ndarray]:
        k = np.array([c[0] for c in counts], dtype=float)
        n = np.array([c[1] for c in counts], dtype=int)
        if len(k) == 0 or (n < 1).any() or (k < 0).any() or (k > n).any():
            raise ValueError(f"counts must be non-empty (k, n) with 0 <= k <= n, got {counts}")
        idx = rng.integers(0, len(k), size=(reps, len(k)))
        draws = rng.binomial(n[idx], k[idx] / n[idx]) / n[idx]
        per_ep = np.concatenate([np.r_[np.ones(int(ki)), np.zeros(int(ni - ki))]
                                 for ki, ni in zip(k, n)])
        return draws.mean(axis=1), float(np.mean(k / n)), per_ep

    ba, ra, ea = boot_rates(counts_a)
    bb, rb, eb = boot_rates(counts_b)
    boot = ba - bb
    est = ra - rb
    iv = _interval(est, boot, level, ea.size + eb.size, _degenerate_words(ea, eb))
    return Comparison(iv, _percentile_p(boot, est), "unpaired bootstrap from per-seed counts "
                      "(seeds, then episodes, within method), percentile p, two-sided",
                      ra, rb, int(max(c[1] for c in counts_a)), len(counts_a), len(counts_b),
                      False, None)


# ----------------------------------------------------------------------------- aggregate view

def iqm(scores: np.ndarray | Sequence[float]) -> float:
    """Interquartile mean: the mean of the middle 50 % of all scores (25 % trimmed each side)."""
    return float(trim_mean(np.asarray(scores, dtype=float).ravel(), 0.25))


def stratified_bootstrap(scores: np.ndarray | Sequence[Sequence[float]],
                         stat: Callable[[np.ndarray], float] = iqm, *, reps: int = 2_000,
                         level: float = 0.95, seed: int | np.random.Generator | None = 0
                         ) -> Interval:
    """``stat`` of a ``(runs, tasks)`` score matrix with a stratified-bootstrap percentile
    interval: within each task (column) the runs are resampled with replacement, independently
    of the other tasks (rliable's ``StratifiedBootstrap``)."""
    x = _matrix(scores)
    rng = _rng(seed)
    runs, tasks = x.shape
    idx = rng.integers(0, runs, size=(reps, runs, tasks))
    cols = np.arange(tasks)[None, None, :]
    boot = np.array([stat(x[idx[r], cols[0]]) for r in range(reps)])
    fixed = bool((np.ptp(x, axis=0) == 0.0).all())  # resampling runs within a task changes nothing
    words = (f"all {x.size} scores identical" if np.ptp(x) == 0.0
             else f"all {runs} runs identical within each task") if fixed else None
    return _interval(float(stat(x)), boot, level, x.size, words)


def aggregate_intervals(scores: Mapping[str, np.ndarray], *, reps: int = 2_000,
                        seed: int = 0) -> dict[str, dict[str, Interval]]:
    """IQM and mean with stratified-bootstrap intervals per method (``{method: (runs,
    tasks)}``)."""
    out = {}
    for i, (name, x) in enumerate(sorted(scores.items())):
        out[name] = {"IQM": stratified_bootstrap(x, iqm, reps=reps, seed=seed + i),
                     "mean": stratified_bootstrap(x, lambda m: float(np.mean(m)), reps=reps,
                                                  seed=seed + i)}
    return out


# ----------------------------------------------------------------------------- words

def format_interval(iv: Interval, scale: float = 100.0, digits: int = 1) -> str:
    """``[lo, hi]`` in display units, or ``n/a (<why>)`` for a degenerate interval."""
    if iv.degenerate:
        return f"n/a ({iv.why})" if iv.why else "n/a (no spread)"
    return f"[{iv.lo * scale:+.{digits}f}, {iv.hi * scale:+.{digits}f}]"


def format_p(p: float) -> str:
    """``p = 0.012`` / ``p < 0.001`` / ``p n/a``."""
    if not math.isfinite(p):
        return "p n/a"
    return "p < 0.001" if p < 0.001 else f"p = {p:.3f}"


__all__ = ["Interval", "Comparison", "paired_rate_diff", "sign_flip_p", "unpaired_rate_diff",
           "iqm", "stratified_bootstrap", "aggregate_intervals", "format_interval", "format_p",
           "DEFAULT_REPS"]
