"""Policy networks: shapes, masking, the all-masked case, SB3 learn() for each preset."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.logger import configure

from evonav.rl.policies import (
    LAPTOP_WIDTHS, PAPER_WIDTHS, POLICY_PRESETS, CrowdAttnExtractor, ExtractorWidths,
    PolicyConfig, RobotHistoryWrapper, get_policy_config, policy_spec, wrap_env_for_policy,
)
from tests.rl_fakes import FakeCrowdVecEnv, fake_obs_space


def _batch(b: int = 3, h: int = 20, seed: int = 0) -> dict[str, th.Tensor]:
    g = th.Generator().manual_seed(seed)
    mask = th.zeros(b, h)
    mask[:, :6] = 1.0
    mask[1, 6:9] = 1.0
    se = th.randn(b, h, 12, generator=g) * 3
    se[mask == 0] = 15.0
    return {"robot_node": th.randn(b, 7, generator=g), "temporal_edges": th.randn(b, 2, generator=g),
            "spatial_edges": se, "visible_masks": mask,
            "detected_human_num": mask.sum(1, keepdim=True)}


@pytest.mark.parametrize("widths", [PAPER_WIDTHS, LAPTOP_WIDTHS, POLICY_PRESETS["proxy_a2c"].widths])
def test_extractor_shape(widths: ExtractorWidths) -> None:
    ext = CrowdAttnExtractor(fake_obs_space(), widths)
    out = ext(_batch())
    assert out.shape == (3, 2 * widths.core_in)
    assert ext.features_dim == 2 * widths.core_in
    assert th.isfinite(out).all()


@pytest.mark.parametrize("widths", [LAPTOP_WIDTHS, POLICY_PRESETS["proxy_a2c"].widths])
def test_masked_human_does_not_change_output(widths: ExtractorWidths) -> None:
    ext = CrowdAttnExtractor(fake_obs_space(), widths).eval()
    obs = _batch()
    with th.no_grad():
        ref = ext(obs)
        obs2 = {k: v.clone() for k, v in obs.items()}
        obs2["spatial_edges"][obs["visible_masks"] == 0] = th.randn(
            int((obs["visible_masks"] == 0).sum()), 12) * 1e6
        out = ext(obs2)
        # and a visible human does change it (the test can fail)
        obs3 = {k: v.clone() for k, v in obs.items()}
        obs3["spatial_edges"][:, 0] += 1.0
        out3 = ext(obs3)
    assert th.equal(ref, out)
    assert not th.allclose(ref, out3)


def test_all_masked_is_finite_and_ignores_padding() -> None:
    ext = CrowdAttnExtractor(fake_obs_space(), LAPTOP_WIDTHS).eval()
    obs = _batch()
    obs["visible_masks"][:] = 0.0
    with th.no_grad():
        a = ext(obs)
        obs["spatial_edges"] = th.randn_like(obs["spatial_edges"]) * 100
        b = ext(obs)
    assert th.isfinite(a).all()
    assert th.equal(a, b)
    # gradient is finite too
    ext.train()
    out = ext(obs).sum()
    out.backward()
    assert all(th.isfinite(p.grad).all() for p in ext.parameters() if p.grad is not None)


def test_bad_inputs_are_clear() -> None:
    from gymnasium import spaces
    with pytest.raises(TypeError, match="Dict"):
        CrowdAttnExtractor(spaces.Box(0, 1, (3,)), LAPTOP_WIDTHS)  # type: ignore[arg-type]
    sp = fake_obs_space()
    del sp.spaces["visible_masks"]
    with pytest.raises(ValueError, match="visible_masks"):
        CrowdAttnExtractor(sp, LAPTOP_WIDTHS)
    with pytest.raises(ValueError, match="divisible"):
        ExtractorWidths(attn_dim=30, n_heads=4)
    with pytest.raises(ValueError, match="gru"):
        PolicyConfig(algo="a2c", recurrence="gru")
    with pytest.raises(ValueError, match="unknown policy preset"):
        get_policy_config("nope")
    with pytest.raises(ValueError, match="unknown PolicyConfig keys"):
        PolicyConfig.from_dict({"bogus": 1})


def test_config_roundtrip() -> None:
    for cfg in POLICY_PRESETS.values():
        assert PolicyConfig.from_dict(cfg.to_dict()) == cfg


def test_history_wrapper_resets_on_done() -> None:
    env = RobotHistoryWrapper(FakeCrowdVecEnv(num_envs=2, horizon=3), k=3)
    obs = env.reset()
    h = obs["robot_history"].reshape(2, 3, 9)
    assert np.allclose(h[:, 0], h[:, 2])
    for _ in range(3):
        obs, _, done, infos = env.step(np.zeros((2, 2), np.float32))
    assert done.all()
    h = obs["robot_history"].reshape(2, 3, 9)
    assert np.allclose(h[:, 0], h[:, 2])  # refilled with the new episode's first frame
    assert infos[0]["terminal_observation"]["robot_history"].shape == (27,)


@pytest.mark.parametrize("preset", ["crowdnav_laptop", "crowdnav_laptop_w64", "crowdnav_laptop_gru", "proxy_a2c"])
def test_sb3_learn_runs(preset: str, tmp_path) -> None:
    from sb3_contrib import RecurrentPPO
    from stable_baselines3 import A2C, PPO

    cfg = get_policy_config(preset)
    env = wrap_env_for_policy(FakeCrowdVecEnv(num_envs=4, horizon=20), cfg)
    policy, kw = policy_spec(cfg)
    if cfg.algo == "a2c":
        model = A2C(policy, env, n_steps=5, policy_kwargs=kw, seed=0, device="cpu")
    elif cfg.recurrence == "gru":
        model = RecurrentPPO(policy, env, n_steps=16, batch_size=32, n_epochs=2, policy_kwargs=kw,
                             seed=0, device="cpu")
    else:
        model = PPO(policy, env, n_steps=16, batch_size=32, n_epochs=2, policy_kwargs=kw, seed=0,
                    device="cpu")
    model.set_logger(configure(str(tmp_path), []))
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(256)
    assert model.num_timesteps >= 256
    changed = any(not th.equal(a, b) for a, b in zip(before, model.policy.parameters()))
    assert changed
    if cfg.recurrence == "gru":
        assert isinstance(model.policy.lstm_actor.gru, th.nn.GRU)


def test_paper_gru_policy_builds() -> None:
    from sb3_contrib import RecurrentPPO
    cfg = POLICY_PRESETS["crowdnav_paper"]
    policy, kw = policy_spec(cfg)
    model = RecurrentPPO(policy, FakeCrowdVecEnv(num_envs=2), n_steps=8, batch_size=16,
                         policy_kwargs=kw, device="cpu")
    assert model.policy.lstm_actor.hidden_size == 128
    assert model.policy.features_extractor.features_dim == 128
    obs = FakeCrowdVecEnv(num_envs=2).reset()
    act, state = model.predict(obs, deterministic=True)
    assert act.shape == (2, 2) and state[0].shape == (1, 2, 128)
