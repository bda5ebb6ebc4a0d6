"""Evaluation of trained policies on the real simulator: determinism, recurrent resets, H counts,
the history input, and a training run on the real env."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from evonav.rl.evaluate import SB3RobotPolicy, evaluate_model, failed_metrics, load_policy, seed_mean_std
from evonav.rl.policies import RobotHistoryWrapper, get_policy_config
from evonav.rl.train import train_candidate
from evonav.sim.config import SimConfig
from tests.rl_fakes import FakeCrowdVecEnv

SIM = SimConfig(human_num=5)
FAST_PPO = {"preset": "ppo_laptop", "num_envs": 4, "n_steps": 32, "n_epochs": 2, "n_minibatches": 2}
SEEDS = [300_000, 300_001, 300_002]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """Real-env trainings (proxy A2C and the laptop GRU policy), a few hundred steps each."""
    out = {}
    for algo, pol in [({"preset": "a2c_proxy", "num_envs": 4}, "proxy_a2c"),
                      (FAST_PPO, "crowdnav_laptop_gru")]:
        d = tmp_path_factory.mktemp(pol)
        res = train_candidate("crowdnav", algo, pol, SIM, 256, 0, d, log_formats=("csv",))
        assert res.ok, res.failure
        out[pol] = res
    return out


def test_training_on_real_env(trained) -> None:
    for pol, res in trained.items():
        assert res.env_steps >= 256 and res.model_path
        assert res.curve[-1]["env_steps"] >= 256


@pytest.mark.parametrize("pol", ["proxy_a2c", "crowdnav_laptop_gru"])
def test_evaluation_is_deterministic(trained, pol) -> None:
    p1 = load_policy(trained[pol].model_path, pol)
    p2 = load_policy(trained[pol].model_path, pol)
    e1, s1 = evaluate_model(p1, SEEDS, SIM, batch_size=3, horizon_steps=40)
    e2, s2 = evaluate_model(p2, SEEDS, SIM, batch_size=2, horizon_steps=40)
    cols = ["seed", "outcome", "steps", "path_length_m", "itr_pct", "min_dist_m"]
    pd.testing.assert_frame_equal(e1[cols], e2[cols])
    assert list(e1["seed"]) == SEEDS
    assert (e1["steps"] <= 40).all()
    assert set(s1.columns) >= {"SR", "CR", "TR", "NT", "PL", "ITR", "SD"}


def test_direct_forward_matches_predict_for_a2c(trained) -> None:
    """The A2C proxy (no history, no recurrence) takes the direct mean-action path; its episodes
    equal the ``predict`` path's on every slot (16 slots, so that path runs 16-row batches)."""
    path = trained["proxy_a2c"].model_path
    seeds = list(range(300_000, 300_016))
    fast = load_policy(path, "proxy_a2c")
    ref = SB3RobotPolicy(load_policy(path, "proxy_a2c").model, "proxy_a2c", direct=False)
    assert fast.direct and not ref.direct
    e1, _ = evaluate_model(fast, seeds, SIM, horizon_steps=40)
    e2, _ = evaluate_model(ref, seeds, SIM, horizon_steps=40, batch_size=16)
    pd.testing.assert_frame_equal(e1, e2, check_exact=True)


def test_recurrent_state_resets_between_episodes(trained) -> None:
    """Sequential episodes in one slot give the same result as fresh policies per episode."""
    path = trained["crowdnav_laptop_gru"].model_path
    seq, _ = evaluate_model(load_policy(path, "crowdnav_laptop_gru"), SEEDS, SIM, batch_size=1,
                            horizon_steps=30)
    for i, s in enumerate(SEEDS):
        one, _ = evaluate_model(load_policy(path, "crowdnav_laptop_gru"), [s], SIM, batch_size=1,
                                horizon_steps=30)
        assert one["steps"].iloc[0] == seq["steps"].iloc[i]
        assert one["path_length_m"].iloc[0] == pytest.approx(seq["path_length_m"].iloc[i], abs=1e-9)


def test_other_human_counts(trained) -> None:
    pol = load_policy(trained["proxy_a2c"].model_path, "proxy_a2c")
    eps, summ = evaluate_model(pol, SEEDS[:2], SIM, human_nums=(5, 10), horizon_steps=20,
                               extra_columns={"train_seed": 0})
    assert sorted(summ["H"].tolist()) == [5, 10]
    assert len(eps) == 4 and (eps["train_seed"] == 0).all()
    with pytest.raises(ValueError, match="human counts"):
        evaluate_model(pol, SEEDS[:1], SIM, human_nums=(25,))
    with pytest.raises(FileNotFoundError):
        load_policy("/nonexistent/model.zip", "proxy_a2c")


def test_seed_mean_std() -> None:
    base = {"setting": "random", "policy": "p", "H": 5, "outcome": "success", "collision": False,
            "timeout": False, "steps": 10, "time_s": 2.5, "nav_time_s": 2.5, "path_length_m": 3.0,
            "intrusion_steps": 0, "itr_pct": 0.0, "intrusion_dist_sum_m": 0.0,
            "intrusion_dist_sqsum_m2": 0.0, "intrusion_dist_mean_m": np.nan, "min_dist_m": 1.0,
            "min_gap_m": 0.4, "return": 1.0, "time_limit_s": 50.0}
    rows = [dict(base, seed=i, success=(i % 2 == 0), train_seed=ts) for ts in (0, 1) for i in range(4)]
    rows[0]["success"] = False
    df = pd.DataFrame(rows)
    out = seed_mean_std(df)
    assert out["n_seeds"].iloc[0] == 2
    assert out["SR"].iloc[0] == pytest.approx(0.375)   # seed 0: 1/4, seed 1: 2/4
    assert out["SR_std"].iloc[0] == pytest.approx(np.std([0.25, 0.5], ddof=1))
    assert failed_metrics()["SR"] == 0.0


def test_history_matches_wrapper() -> None:
    """The evaluation-time history equals what the training wrapper feeds the policy."""
    cfg = get_policy_config("crowdnav_laptop")
    env = FakeCrowdVecEnv(num_envs=2, horizon=4)
    wrapped = RobotHistoryWrapper(FakeCrowdVecEnv(num_envs=2, horizon=4), cfg.history_len)
    pol = SB3RobotPolicy(model=None, policy_cfg=cfg)
    pol._ensure(2)
    o_raw, o_wr = env.reset(), wrapped.reset()
    for t in range(9):
        got = pol.observe(o_raw)["robot_history"]
        np.testing.assert_allclose(got, o_wr["robot_history"])
        pol._start[:] = False
        a = np.full((2, 2), 0.3, np.float32)
        o_raw, _, d, _ = env.step(a)
        o_wr, _, _, _ = wrapped.step(a)
        pol._start[d] = True
