"""Which setting's half each recorded stage run served, in a results folder's ``stage_times.csv``.

A stage run of one setting lives in a folder ending in that setting (``out/stage3/no_random``). A
stage that serves every setting of its run (``out/baselines_classical``, ``out/baselines_learned``,
``out/table_main``) has no setting in its folder; in a folder merged from runs of one setting each
(``scripts/snapshot_results.py --merge``) it belongs to the run that made it, which is taken to be
the setting whose own stage runs started nearest to it (the median of their start times).
Used by ``scripts/snapshot_results.py`` (a re-run of a half replaces that half's shared runs) and
``benchmarks/half_time.py`` (each half's floors count its own shared runs once).
"""

from __future__ import annotations

import pandas as pd

from evonav.sim.config import SETTINGS  # the simulator settings a stage folder can end in


def folder_setting(times: pd.DataFrame) -> pd.Series:
    """The setting a row's folder ends in, or None for a shared stage (index of ``times``)."""
    last = times["folder"].astype(str).str.rsplit("/", n=1).str[-1]
    return last.where(last.isin(SETTINGS), None)


def serving_setting(times: pd.DataFrame) -> pd.Series:
    """The setting each stage run served (index of ``times``): its folder's, or for a shared
    stage the setting whose own runs' median start is nearest to its start (None when ``times``
    holds no per-setting run at all)."""
    own = folder_setting(times)
    start = pd.to_datetime(times["started"], utc=True)
    centres = {s: start[own == s].median() for s in SETTINGS if (own == s).any()}
    out = own.copy().astype(object)
    if not centres:
        return out
    names = list(centres)
    for i in times.index[own.isna()]:
        gaps = [abs(start[i] - centres[s]) for s in names]
        out[i] = names[gaps.index(min(gaps))]
    return out
