"""Comparing two code paths' episode tables in a way that holds on any x86-64 CPU.

Two paths that feed the same network differently shaped batches (16 padded rows against all the
active slots, say) may be dispatched to different BLAS / oneDNN kernels: the float32 sums are
then added in another order and the last bits of an action differ. On one CPU the kernels may
happen to agree (the paths were bit-identical on the Intel AMX machine the old tests were made
on) and on another they do not (AMD EPYC, AVX2: ``path_length_m`` differed by 9e-10 m in 2 of
20 episodes). What must hold everywhere:

- every non-float column is equal: outcome, steps, seeds, counts, ids;
- every float column agrees within :data:`RTOL` / :data:`ATOL`.

The tolerance comes from float32 rounding. A kernel change moves an action component by a few
units of roundoff ``u = 2**-24`` (6e-8) relative; a metric accumulated over an episode (path
length, jerk) adds at most 197 such per-step errors, so even with every error of one sign it
moves by about ``197 * 8 * u`` = 1e-4 relative: that is :data:`RTOL`. Measured: 2e-8 relative
(errors of random sign), so a real change of behaviour, which moves a metric by far more, still
fails. ``ATOL`` (1e-6, in the metric's own unit) is for values near zero.

This tolerance is for two code paths on one CPU, where only the row batching differs. Between two
kernel *families* the whole forward rounds differently at every step, and over a long 20-human
episode the trajectories drift further apart (up to 1.3e-2 m of path length, no outcome changed:
``benchmarks/results/cross_kernel.txt``); that comparison is a benchmark, not a test.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

RTOL = 1e-4
ATOL = 1e-6


def assert_episodes_match(got: pd.DataFrame, ref: pd.DataFrame, *, rtol: float = RTOL,
                          atol: float = ATOL) -> None:
    """Same columns, index and dtypes; non-float columns identical; float columns within the
    tolerance (NaN where the other has NaN)."""
    assert list(got.columns) == list(ref.columns)
    pd.testing.assert_index_equal(got.index, ref.index)
    floats = [c for c in ref.columns if pd.api.types.is_float_dtype(ref[c])]
    others = [c for c in ref.columns if c not in floats]
    pd.testing.assert_frame_equal(got[others], ref[others], check_exact=True)
    for c in floats:
        assert got[c].dtype == ref[c].dtype, c
        np.testing.assert_allclose(got[c].to_numpy(), ref[c].to_numpy(), rtol=rtol, atol=atol,
                                   equal_nan=True, err_msg=f"column {c!r}")
