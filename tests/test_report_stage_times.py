"""evonav.report.stage_times: which half each recorded stage run of a merged results folder served."""

from __future__ import annotations

import pandas as pd

from evonav.report.stage_times import folder_setting, serving_setting


def _times(rows):
    return pd.DataFrame([{"folder": f, "started": t} for f, t in rows])


def test_own_folders_name_their_setting_and_shared_runs_go_to_the_nearest_half():
    t = _times([("out/stage3/no_random", "2026-12-20T02:00:00+00:00"),
                ("out/final_card/no_random", "2026-12-20T06:00:00+00:00"),
                ("out/baselines_learned", "2026-12-20T03:00:00+00:00"),
                ("out/stage3/random", "2026-12-24T12:00:00+00:00"),
                ("out/baselines_learned", "2026-12-24T13:00:00+00:00"),
                ("out/table_main", "2026-12-24T20:00:00+00:00")])
    assert list(folder_setting(t)) == ["no_random", "no_random", None, "random", None, None]
    assert list(serving_setting(t)) == ["no_random", "no_random", "no_random", "random",
                                        "random", "random"]


def test_no_per_setting_run_leaves_shared_runs_unassigned():
    t = _times([("out/baselines_classical", "2026-12-20T02:00:00+00:00")])
    assert list(serving_setting(t)) == [None]
