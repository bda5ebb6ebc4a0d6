"""Stage II's short horizon with outcomes at the full episode length (evonav.rl.horizon): the
short view is the short evaluation, the full outcome is the full evaluation's, and an episode
cut at T_short that would time out at the full length is recorded as a timeout there."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from evonav.rl.evaluate import evaluate_model, seed_mean_std
from evonav.rl.horizon import cut_share, evaluate_short_full, outcome_view, truncate_record
from evonav.sim.config import SimConfig
from evonav.sim.policies import ORCAPolicy, ScaledPolicy

SIM = SimConfig(human_num=5)
SEEDS = list(range(300_000, 300_012))
T_SHORT = 40


@pytest.fixture(scope="module")
def slow_orca():
    """A slow robot (ORCA at 0.3 x speed): most episodes outlast T_SHORT; some reach the goal
    later, some collide later, some time out at the full length."""
    pol = ScaledPolicy(ORCAPolicy(), 0.3)
    view = evaluate_short_full(pol, SEEDS, SIM, horizon_steps=T_SHORT, human_nums=[5],
                               batch_size=16, extra_columns={"train_seed": 0})
    short, _ = evaluate_model(pol, SEEDS, SIM, horizon_steps=T_SHORT, human_nums=[5])
    full, _ = evaluate_model(pol, SEEDS, SIM, human_nums=[5])
    return view, short, full


def test_short_view_is_the_short_evaluation(slow_orca):
    view, short, _ = slow_orca
    cols = [c for c in short.columns if c != "return"]
    pd.testing.assert_frame_equal(view[cols].reset_index(drop=True),
                                  short[cols].reset_index(drop=True), check_exact=True)
    assert (view["cut"] == (short["timeout"] & (short["steps"] >= T_SHORT))).all()


def test_full_outcome_is_the_full_evaluation(slow_orca):
    view, _, full = slow_orca
    assert list(view["outcome_full"]) == list(full["outcome"])
    assert list(view["steps_full"]) == list(full["steps"])
    agg = seed_mean_std(outcome_view(view)).iloc[0]
    ref = seed_mean_std(full.assign(train_seed=0)).iloc[0]
    for m in ("SR", "CR", "TR", "NT"):
        assert agg[m] == pytest.approx(ref[m], nan_ok=True), m


def test_a_would_be_timeout_is_recorded_at_full_length(slow_orca):
    view, short, _ = slow_orca
    cut = view[view["cut"]]
    real = cut[cut["outcome_full"] == "timeout"]
    assert len(real) >= 1, "some cut episode times out at the full length"
    assert (real["steps_full"] == SIM.max_steps).all() and SIM.max_steps > T_SHORT
    assert (cut["outcome_full"] == "success").any(), "some cut episode succeeds later"
    # the short evaluation counted every cut episode as a timeout; the full outcome does not
    tr_short = float(short["timeout"].mean())
    tr_full = float((view["outcome_full"] == "timeout").mean())
    assert tr_full < tr_short and tr_full == pytest.approx(len(real) / len(view))
    assert cut_share(view, 5) == pytest.approx(float(view["cut"].mean()))
    v = outcome_view(view)
    assert (v.loc[real.index, "timeout"]).all() and not v.loc[real.index, "success"].any()


def test_truncate_record_keeps_an_episode_that_ended_before():
    from evonav.sim.rollout import run_episodes

    rec = run_episodes(ScaledPolicy(ORCAPolicy(), 0.3), SEEDS[:1], SIM)[0]
    short = truncate_record(rec, 10)
    assert short.num_steps == 10 and short.outcome == "timeout"
    assert np.array_equal(short.robot_pos, rec.robot_pos[:11])
    same = truncate_record(rec, rec.num_steps + 5)
    assert same.num_steps == rec.num_steps and same.outcome == rec.outcome
    assert same.time_limit == pytest.approx((rec.num_steps + 5) * SIM.dt + SIM.timeout_margin)
