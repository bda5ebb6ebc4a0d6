"""train_candidate on the fake env: result fields, files, failing candidates, config errors."""

from __future__ import annotations

import json
import math

import pytest

from evonav.rewards.errors import CandidateError
from evonav.rl.train import (
    ALGO_PRESETS, AlgoConfig, RewardSpec, TrainResult, as_reward_spec, get_algo_config,
    load_model, train_candidate,
)
from tests.rl_fakes import FakeCrowdVecEnv

FAST_PPO = {"preset": "ppo_laptop", "num_envs": 4, "n_steps": 16, "n_epochs": 2, "n_minibatches": 2}
FAST_A2C = {"preset": "a2c_proxy", "num_envs": 4}


def fake_factory(sim_cfg, num_envs, reward, seed):
    assert reward == "crowdnav"
    return FakeCrowdVecEnv(num_envs=num_envs, seed=seed % 1000, horizon=20)


def failing_factory(fail_at: int):
    calls = {"n": 0}

    def reward_fn(state):
        calls["n"] += 1
        if calls["n"] > fail_at:
            raise CandidateError("exception", "line 3: ZeroDivisionError: division by zero")
        return 0.0

    def factory(sim_cfg, num_envs, reward, seed):
        return FakeCrowdVecEnv(num_envs=num_envs, seed=1, horizon=20, reward_fn=reward_fn)
    return factory


@pytest.mark.parametrize("algo,policy", [(FAST_A2C, "proxy_a2c"), (FAST_PPO, "crowdnav_laptop"),
                                         (FAST_PPO, "crowdnav_laptop_gru")])
def test_train_builtin_reward(algo, policy, tmp_path) -> None:
    res = train_candidate("crowdnav", algo, policy, None, 300, 0, tmp_path / "run",
                          env_factory=fake_factory, log_formats=("csv",), curve_rows=5)
    assert res.ok and res.failure is None
    assert res.env_steps >= 300
    assert res.wall_s > 0 and res.cpu_s > 0
    assert res.gpu_s == 0.0 and res.device == "cpu"  # GPU-seconds count only CUDA trainings
    assert (tmp_path / "run" / "model.zip").is_file()
    assert (tmp_path / "run" / "sb3" / "progress.csv").is_file()
    assert res.curve and res.curve[-1]["env_steps"] >= 300
    assert any(r["episodes"] > 0 for r in res.curve)
    saved = json.loads((tmp_path / "run" / "train_result.json").read_text())
    assert TrainResult.from_dict(saved).env_steps == res.env_steps
    model = load_model(res.model_path, policy)
    obs = FakeCrowdVecEnv(num_envs=1).reset()
    if policy == "crowdnav_laptop":
        from evonav.rl.policies import RobotHistoryWrapper
        obs = RobotHistoryWrapper(FakeCrowdVecEnv(num_envs=1), 4).reset()
    act, _ = model.predict(obs, deterministic=True)
    assert act.shape == (1, 2)


def test_failing_candidate_returns_typed_failure(tmp_path) -> None:
    res = train_candidate("crowdnav", FAST_PPO, "crowdnav_laptop", None, 2000, 0, tmp_path,
                          env_factory=failing_factory(100))
    assert not res.ok
    assert res.failure["kind"] == "exception"
    assert "ZeroDivisionError" in res.failure["message"]
    assert 0 < res.failure["env_steps"] < 2000
    assert res.model_path is None and not (tmp_path / "model.zip").exists()
    assert json.loads((tmp_path / "train_result.json").read_text())["ok"] is False


def test_same_seed_same_curve(tmp_path) -> None:
    a = train_candidate("crowdnav", FAST_A2C, "proxy_a2c", None, 200, 3, tmp_path / "a",
                        env_factory=fake_factory, save_model=False, log_formats=())
    b = train_candidate("crowdnav", FAST_A2C, "proxy_a2c", None, 200, 3, tmp_path / "b",
                        env_factory=fake_factory, save_model=False, log_formats=())
    ka = [(r["env_steps"], r["ep_rew_mean"]) for r in a.curve]
    kb = [(r["env_steps"], r["ep_rew_mean"]) for r in b.curve]
    assert len(ka) == len(kb)
    for (sa, ra), (sb, rb) in zip(ka, kb):
        assert sa == sb and (ra == rb or (math.isnan(ra) and math.isnan(rb)))


def test_config_errors(tmp_path) -> None:
    with pytest.raises(ValueError, match="does not match"):
        train_candidate("crowdnav", "a2c_proxy", "crowdnav_laptop", None, 10, 0, tmp_path,
                        env_factory=fake_factory)
    with pytest.raises(ValueError, match="steps"):
        train_candidate("crowdnav", FAST_A2C, "proxy_a2c", None, 0, 0, tmp_path,
                        env_factory=fake_factory)
    with pytest.raises(ValueError, match="log formats"):
        train_candidate("crowdnav", FAST_A2C, "proxy_a2c", None, 10, 0, tmp_path,
                        env_factory=fake_factory, log_formats=("xml",))
    with pytest.raises(ValueError, match="unknown algo preset"):
        get_algo_config("sac")
    with pytest.raises(ValueError, match="unknown AlgoConfig keys"):
        get_algo_config({"lr": 1})
    with pytest.raises(ValueError, match="divisible"):
        AlgoConfig(num_envs=3, n_steps=5, n_minibatches=2)
    with pytest.raises(ValueError, match="source"):
        RewardSpec(kind="candidate", name="c")
    assert as_reward_spec("builtin:crowdnav") == RewardSpec()
    assert as_reward_spec("file:/x/cand_3.py").name == "cand_3"
    assert ALGO_PRESETS["ppo_paper"].rollout_steps == 480


RAISES_LATER = '''
def compute_reward(inst, traj):
    if inst["step"] > 5:
        return 1.0 / (inst["step"] - inst["step"])
    return 0.0
'''
GOOD = '''
import numpy as np
def compute_reward(inst, traj):
    return -float(np.linalg.norm(traj[-1] - inst["robot_goal"])) * 0.01
'''


def test_real_env_candidate_rewards(tmp_path) -> None:
    """Candidates through the real loader, GuardedReward and simulator."""
    from evonav.rl.train import RewardSpec
    from evonav.sim.config import SimConfig

    sim = SimConfig(human_num=5)
    bad = train_candidate(RewardSpec(kind="candidate", name="bad", source=RAISES_LATER),
                          FAST_A2C, "proxy_a2c", sim, 400, 0, tmp_path / "bad")
    assert not bad.ok and bad.failure["kind"] == "exception"
    assert "ZeroDivisionError" in bad.failure["message"]
    assert 0 < bad.failure["env_steps"] < 400
    syntax = train_candidate(RewardSpec(kind="candidate", name="syn", source="def compute_reward(:"),
                             FAST_A2C, "proxy_a2c", sim, 400, 0, tmp_path / "syn")
    assert not syntax.ok and syntax.failure["kind"] == "syntax" and syntax.env_steps == 0
    good = train_candidate(RewardSpec(kind="candidate", name="good", source=GOOD,
                                      limits={"call_timeout_s": 2.0}),
                           FAST_A2C, "proxy_a2c", sim, 200, 0, tmp_path / "good")
    assert good.ok, good.failure
    assert good.curve


def test_build_model_bounds_unbounded_action_space() -> None:
    """An unbounded action space (CrowdNav++'s) still gives a working SB3 model."""
    import numpy as np
    from gymnasium import spaces

    from evonav.rl.policies import get_policy_config, wrap_env_for_policy
    from evonav.rl.train import build_model

    pol = get_policy_config("crowdnav_laptop")
    raw = FakeCrowdVecEnv(num_envs=2)
    raw.action_space = spaces.Box(-np.inf, np.inf, (2,), np.float32)
    model = build_model(get_algo_config("ppo_laptop"), pol, wrap_env_for_policy(raw, pol), seed=0)
    assert np.isfinite(model.action_space.high).all()
