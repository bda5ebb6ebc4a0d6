"""evonav.report.stats against reference cases: a known difference, null data whose p-values
must be about uniform, degenerate input (never "± 0"), scipy.stats.bootstrap where the two
compute the same thing, and the exact sign-flip test on hand-countable cases. Tolerances are
Monte-Carlo sized, not float-bit sized."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats as sps

from evonav.report import stats as S


def _outcomes(rng, p_scen, seeds, shift=0.0):
    p = np.clip(p_scen + shift, 0, 1)
    return (rng.random((seeds, p.shape[-1])) < p).astype(float)


def test_known_difference_is_found_and_covered():
    rng = np.random.default_rng(1)
    p = rng.uniform(0.2, 0.6, 400)
    a, b = _outcomes(rng, p, 3, 0.3), _outcomes(rng, p, 3)
    c = S.paired_rate_diff(a, b, reps=4000, seed=2)
    assert c.paired and c.n_scenarios == 400 and (c.seeds_a, c.seeds_b) == (3, 3)
    assert c.diff.estimate == pytest.approx(a.mean() - b.mean())
    assert c.diff.lo > 0 and c.diff.excludes(0.0) and not c.diff.degenerate
    assert c.diff.lo < 0.3 < c.diff.hi
    assert c.p < 0.01 and c.p_sign_flip < 0.01
    assert "paired bootstrap" in c.p_method
    assert S.format_interval(c.diff).startswith("[+")


def test_pairing_narrows_the_interval_on_shared_difficulty():
    """Scenario difficulty shared by both methods cancels in the paired interval only."""
    rng = np.random.default_rng(3)
    p = rng.choice([0.02, 0.98], 300)        # scenarios are mostly easy or mostly hard
    a, b = _outcomes(rng, p, 3), _outcomes(rng, p, 3)
    paired = S.paired_rate_diff(a, b, reps=3000, seed=0).diff
    unpaired = S.unpaired_rate_diff([(int(r.sum()), len(r)) for r in a],
                                    [(int(r.sum()), len(r)) for r in b], reps=3000, seed=0).diff
    assert paired.lo <= 0 <= paired.hi
    assert (paired.hi - paired.lo) < 0.6 * (unpaired.hi - unpaired.lo)


def _null_p_values(seed_sd, sims=200, seeds=3):
    rng = np.random.default_rng(7)
    ps, flips = [], []
    for _ in range(sims):
        p = rng.uniform(0.1, 0.9, 100)
        a, b = (_outcomes(rng, p + rng.normal(0, seed_sd, (seeds, 1)), seeds) for _ in range(2))
        c = S.paired_rate_diff(a, b, reps=600, seed=rng)
        ps.append(c.p)
        flips.append(c.p_sign_flip)
    return np.array(ps), np.array(flips)


def test_null_p_values_are_about_uniform_with_seed_effects():
    """Same method twice, with a training-seed effect of 8 pts SD (the laptop table's size):
    the bootstrap p-value is about uniform; the sign-flip test, blind to seeds, rejects far
    too often (why the claims use the bootstrap)."""
    ps, flips = _null_p_values(0.08)
    assert 0.40 < ps.mean() < 0.62
    assert 0.01 <= (ps < 0.05).mean() <= 0.11
    assert 0.35 <= (ps < 0.5).mean() <= 0.65
    assert (flips < 0.05).mean() > 0.15


def test_null_without_seed_effects_is_valid_and_conservative():
    ps, flips = _null_p_values(0.0)
    assert (ps < 0.05).mean() <= 0.06 and ps.mean() > 0.45
    assert (flips < 0.05).mean() <= 0.1 and 0.4 < flips.mean() < 0.62   # exact test, ~uniform


def test_degenerate_input_is_reported_not_plus_minus_zero():
    zeros = np.zeros((3, 100))
    c = S.paired_rate_diff(zeros, zeros)
    assert c.diff.degenerate and c.diff.estimate == 0 and c.p == 1.0
    assert S.format_interval(c.diff) == "n/a (all 600 episodes identical)"
    assert not c.diff.excludes(0.0)
    c = S.paired_rate_diff(np.ones((2, 50)), zeros[:, :50])
    assert c.diff.degenerate and c.diff.estimate == 1.0 and c.diff.excludes(0.0)
    assert S.format_interval(c.diff) == "n/a (all 250 episodes identical within each method)"
    assert c.p_sign_flip < 1e-3
    u = S.unpaired_rate_diff([(0, 100)] * 3, [(0, 100)] * 3)
    assert u.diff.degenerate and "± 0" not in S.format_interval(u.diff)
    iv = S.stratified_bootstrap(np.full((3, 4), 0.77), reps=50)
    assert iv.degenerate and S.format_interval(iv) == "n/a (all 12 scores identical)"
    iv = S.stratified_bootstrap(np.tile([0.1, 0.5], (3, 1)), reps=50)
    assert iv.degenerate and "within each task" in iv.why


def test_paired_interval_matches_scipy_bootstrap_for_one_seed():
    rng = np.random.default_rng(11)
    p = rng.uniform(0.1, 0.9, 250)
    a, b = _outcomes(rng, p, 1, 0.1), _outcomes(rng, p, 1)
    ours = S.paired_rate_diff(a, b, reps=20_000, seed=5).diff
    ref = sps.bootstrap((a[0], b[0]), lambda x, y, axis: np.mean(x - y, axis=axis), paired=True,
                        vectorized=True, method="percentile", n_resamples=20_000,
                        random_state=np.random.default_rng(6)).confidence_interval
    assert ours.lo == pytest.approx(ref.low, abs=0.012)
    assert ours.hi == pytest.approx(ref.high, abs=0.012)


def test_iqm_and_stratified_bootstrap_against_scipy():
    assert S.iqm(np.arange(100)) == pytest.approx(49.5)
    assert S.iqm([0, 0, 1, 1, 1, 1, 100, -100]) == pytest.approx(0.75)   # mean of 0, 1, 1, 1
    x = np.random.default_rng(2).normal(0.5, 0.2, (60, 1))
    ours = S.stratified_bootstrap(x, reps=4000, seed=1)
    ref = sps.bootstrap((x[:, 0],), lambda v, axis: sps.trim_mean(v, 0.25, axis=axis),
                        vectorized=True, method="percentile", n_resamples=4000,
                        random_state=np.random.default_rng(3)).confidence_interval
    assert ours.estimate == pytest.approx(S.iqm(x))
    assert ours.lo == pytest.approx(ref.low, abs=0.02)
    assert ours.hi == pytest.approx(ref.high, abs=0.02)
    # stratified: a task whose runs agree contributes no spread
    two = np.column_stack([x[:10, 0], np.full(10, 0.3)])
    agg = S.aggregate_intervals({"m": two}, reps=500)
    assert set(agg["m"]) == {"IQM", "mean"} and not agg["m"]["mean"].degenerate
    assert agg["m"]["mean"].estimate == pytest.approx(two.mean())


def test_sign_flip_exact_cases():
    assert S.sign_flip_p([1, 1, 1]) == pytest.approx(0.25)      # 2 of 8 patterns as extreme
    assert S.sign_flip_p([1, -1]) == pytest.approx(1.0)
    assert S.sign_flip_p([0, 0, 0]) == 1.0
    assert S.sign_flip_p([1, 1, 1, 1, 0]) == pytest.approx(2 * 2 / 32)
    big = np.ones(40)
    assert S.sign_flip_p(big, reps=2000) == pytest.approx(1 / 2001)


def test_bad_input_is_rejected():
    with pytest.raises(ValueError, match="same scenarios"):
        S.paired_rate_diff(np.zeros((2, 5)), np.zeros((2, 6)))
    with pytest.raises(ValueError, match="non-empty finite"):
        S.paired_rate_diff(np.zeros((0, 5)), np.zeros((2, 5)))
    with pytest.raises(ValueError, match="0 <= k <= n"):
        S.unpaired_rate_diff([(5, 3)], [(1, 3)])
    assert S.format_p(0.0004) == "p < 0.001" and S.format_p(0.0123) == "p = 0.012"
