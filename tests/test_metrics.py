"""Metrics on hand-built episodes: every number below is worked out by hand in the docstrings of
tests/metrics_helpers.py."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from metrics_helpers import episode_a, episode_b, episode_c, make_record

from evonav.sim import metrics as M


def test_intrusion_mask_excludes_reset_and_terminal_steps():
    rec = episode_a()
    d = M.intrusion_distances(rec)
    assert d == pytest.approx([0.1, 0.45, 0.65, 0.2, 0.0])
    assert M.intrusion_mask(rec).tolist() == [False, True, False, True, False]


def test_episode_row_a_success():
    row = M.episode_metrics(episode_a())
    assert row["outcome"] == "success" and row["success"] and not row["collision"]
    assert row["H"] == 2 and row["steps"] == 4 and row["seed"] == 1
    assert row["time_s"] == pytest.approx(1.0)
    assert row["nav_time_s"] == pytest.approx(1.0)
    assert row["path_length_m"] == pytest.approx(11.0)
    assert row["intrusion_steps"] == 2
    assert row["itr_pct"] == pytest.approx(50.0)
    assert row["intrusion_dist_sum_m"] == pytest.approx(0.65)
    assert row["intrusion_dist_sqsum_m2"] == pytest.approx(0.45**2 + 0.2**2)
    assert row["intrusion_dist_mean_m"] == pytest.approx(0.325)
    assert row["min_dist_m"] == pytest.approx(3.0)
    assert row["min_gap_m"] == pytest.approx(2.4)
    assert row["return"] == pytest.approx(10.0)  # rewards 1+2+3+4 (row 0 is not a step)


def test_episode_rows_b_collision_c_timeout():
    b = M.episode_metrics(episode_b())
    assert b["collision"] and math.isnan(b["nav_time_s"])
    assert b["path_length_m"] == pytest.approx(2.0)
    assert b["intrusion_steps"] == 1 and b["itr_pct"] == pytest.approx(50.0)
    assert b["min_dist_m"] == pytest.approx(0.5) and b["min_gap_m"] == pytest.approx(-0.2)
    c = M.episode_metrics(episode_c())
    assert c["timeout"] and c["path_length_m"] == 0.0
    assert c["intrusion_steps"] == 0 and c["itr_pct"] == 0.0
    assert math.isnan(c["intrusion_dist_mean_m"])
    assert c["min_dist_m"] == pytest.approx(1.0) and c["min_gap_m"] == pytest.approx(0.4)


def test_intrusion_threshold_is_a_parameter():
    # with 0.7 m, t=2 (0.65 m) also counts: 3 of 4 steps
    row = M.episode_metrics(episode_a(), intrusion_dist=0.7)
    assert row["intrusion_steps"] == 3 and row["itr_pct"] == pytest.approx(75.0)


def test_crowdnav_compat_path_length_jumps_to_next_start():
    rec = episode_a()
    # the whole path 11 + the reset jump |(6,4) - (6,9)| = 16
    assert M.path_length(rec, crowdnav_compat=True, next_start=(6, 4)) == pytest.approx(16.0)
    assert M.path_length(rec) == pytest.approx(11.0)
    with pytest.raises(ValueError, match="next_start"):
        M.path_length(rec, crowdnav_compat=True)
    with pytest.raises(ValueError, match="next_starts"):
        M.episodes_table([rec], crowdnav_compat=True)


def test_crowdnav_compat_itr_counts_the_reset_state_over_t_plus_one_steps():
    rec = episode_a()
    assert M.intrusion_mask(rec, crowdnav_compat=True).tolist() == [True, True, False, True, False]
    row = M.episode_metrics(rec, crowdnav_compat=True, next_start=(6, 4))
    assert row["intrusion_steps"] == 3 and row["itr_pct"] == pytest.approx(60.0)  # 3 of 5
    assert row["intrusion_dist_sum_m"] == pytest.approx(0.1 + 0.45 + 0.2)
    assert row["path_length_m"] == pytest.approx(16.0)
    assert row["nav_time_s"] == pytest.approx(1.0)  # CrowdNav++'s time before its extra step


def test_aggregate_three_episodes():
    df = M.episodes_table([episode_a(), episode_b(), episode_c()])
    assert len(df) == 3 and list(df["seed"]) == [1, 2, 3]
    agg = M.aggregate(df)
    assert (agg["episodes"], agg["successes"], agg["collisions"], agg["timeouts"]) == (3, 1, 1, 1)
    assert agg["SR"] == pytest.approx(1 / 3) and agg["CR"] == pytest.approx(1 / 3)
    assert agg["TR"] == pytest.approx(1 / 3)
    assert agg["SR_std"] == pytest.approx(math.sqrt(1 / 3))  # sample std of [1, 0, 0]
    assert agg["NT"] == pytest.approx(1.0) and math.isnan(agg["NT_std"])
    assert agg["PL"] == pytest.approx(13 / 3)
    assert agg["ITR"] == pytest.approx(100 / 3)
    # SD pools intrusion steps over episodes: (0.45 + 0.2 + 0.3) / 3 -- not a mean of means
    assert agg["intrusion_steps"] == 3
    assert agg["SD"] == pytest.approx(0.95 / 3)
    assert agg["SD_std"] == pytest.approx(0.125830, abs=1e-6)
    # SD_paper: mean of per-episode minimum distances (3 + 0.5 + 1) / 3
    assert agg["SD_paper"] == pytest.approx(1.5)


def test_nt_without_successes():
    df = M.episodes_table([episode_b(), episode_c()])
    assert math.isnan(M.aggregate(df)["NT"])
    assert M.aggregate(df, crowdnav_compat=True)["NT"] == pytest.approx(50.0)
    assert math.isnan(M.aggregate(M.episodes_table([episode_c()]))["SD"])  # no intrusions


def test_summarize_groups_and_flat_metrics():
    recs = [episode_a(), episode_b(), episode_c()]
    recs[2].policy = "other"
    df = M.episodes_table(recs)
    assert len(M.summarize(df)) == 3  # default groups include H (A has 2 humans, B and C 1)
    s = M.summarize(df, by=("setting", "policy"))
    assert list(s["policy"]) == ["hand", "other"]
    hand = s[s["policy"] == "hand"].iloc[0]
    assert hand["episodes"] == 2 and hand["SR"] == pytest.approx(0.5)
    assert hand["SD"] == pytest.approx(0.95 / 3)
    other = s[s["policy"] == "other"].iloc[0]
    assert other["TR"] == 1.0 and math.isnan(other["SR_std"])
    flat = M.flat_metrics(s)
    assert flat["hand.random.SR"] == pytest.approx(0.5)
    assert flat["other.random.SD"] is None  # NaN -> JSON null
    assert flat["other.random.episodes"] == 1
    txt = M.format_summary(s)
    assert txt.loc[0, "SR [%]"] == "50.00 ± 70.71"
    assert txt.loc[1, "NT [s]"] == "n/a"
    with pytest.raises(ValueError, match="unique"):
        M.flat_metrics(s, by=("setting",))


def test_table_is_tidy_and_roundtrips_csv(tmp_path):
    df = M.episodes_table([episode_a(), episode_b()])
    p = tmp_path / "e.csv"
    df.to_csv(p, index=False)
    back = pd.read_csv(p)
    assert M.aggregate(back)["SR"] == pytest.approx(0.5)
    assert M.episodes_table([]).empty


def test_bad_input_is_rejected_with_clear_errors():
    rec = episode_a()
    rec.truth_future = None
    with pytest.raises(ValueError, match="truth_future is None"):
        M.episode_metrics(rec)
    rec = episode_a()
    rec.outcome = "won"
    with pytest.raises(ValueError, match="outcome"):
        M.episode_metrics(rec)
    rec = episode_a()
    rec.human_pos = rec.human_pos[:-1]
    with pytest.raises(ValueError, match="human_pos"):
        M.episode_metrics(rec)
    with pytest.raises(ValueError, match="missing columns"):
        M.aggregate(pd.DataFrame({"x": [1]}))
    with pytest.raises(ValueError, match="empty"):
        M.summarize(M.episodes_table([]))


def test_no_humans():
    rec = make_record([(0, 0), (1, 0)], np.zeros((0, 2)), [], "success")
    row = M.episode_metrics(rec)
    assert row["H"] == 0 and row["intrusion_steps"] == 0 and math.isinf(row["min_dist_m"])
