"""The gymnasium env (both checkers) and the SB3 VecEnv (auto-reset, infos, seeds, records)."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

from evonav.sim.config import SimConfig
from evonav.sim.env import ENV_ID, CrowdNavEnv, CrowdNavVecEnv

SMALL = SimConfig(human_num=5, max_human_num=8)


def test_gymnasium_env_checker():
    from gymnasium.utils.env_checker import check_env

    env = gym.make(ENV_ID, config=SMALL).unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env, skip_render_check=True)


def test_sb3_env_checker():
    from stable_baselines3.common.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(CrowdNavEnv(SMALL), warn=False)


def test_single_env_episode_and_seeding():
    env = CrowdNavEnv(SMALL, record=True)
    o1, info = env.reset(seed=7)
    assert info["seed"] == 7 and o1["spatial_edges"].shape == (8, 12)
    assert env.observation_space.contains(o1)
    o2, _ = env.reset(seed=7)
    for k in o1:
        np.testing.assert_array_equal(o1[k], o2[k])
    term = trunc = False
    n = 0
    while not (term or trunc):
        _, r, term, trunc, info = env.step(np.array([0.0, 0.0], np.float32))
        n += 1
    assert info["outcome"] in ("collision", "timeout") and term and not trunc
    assert env.last_record.num_steps == n and env.last_record.seed == 7
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(2))
    env2 = CrowdNavEnv(SMALL.replace(timeout_truncates=True))
    env2.reset(seed=7)
    env2.world.t[0] = env2.world.max_steps - 1
    env2.world.robot_pos[0] = [30.0, 30.0]
    _, _, term, trunc, info = env2.step(np.zeros(2))
    assert trunc and not term and info["outcome"] == "timeout"


def test_vec_env_auto_reset_infos_and_records():
    seeds = [101, 102, 103, 104, 105]
    env = CrowdNavVecEnv(2, SMALL, seeds=seeds, record=True, policy_name="still")
    obs = env.reset()
    assert obs["spatial_edges"].shape == (2, 8, 12) and obs["robot_node"].dtype == np.float32
    ep_rew = np.zeros(2)
    finished = []
    for _ in range(2000):
        obs, rew, dones, infos = env.step(np.zeros((2, 2)))
        ep_rew += rew
        for i in np.nonzero(dones)[0]:
            inf = infos[i]
            assert inf["outcome"] in ("success", "collision", "timeout")
            assert inf["episode"]["r"] == pytest.approx(ep_rew[i], abs=1e-4)
            assert set(inf["terminal_observation"]) == set(obs)
            assert inf["TimeLimit.truncated"] is False
            finished.append(inf["seed"])
            ep_rew[i] = 0
        if env.all_inactive:
            break
    assert sorted(finished) == seeds
    recs = env.pop_records()
    assert sorted(r.seed for r in recs) == seeds and env.pop_records() == []
    r0 = next(r for r in recs if r.seed == 101)
    assert r0.policy == "still" and r0.rewards.shape == (r0.num_steps + 1,)
    assert r0.rewards[0] == 0.0
    # after the list is exhausted the envs stay inactive and say so
    _, rew, dones, infos = env.step(np.zeros((2, 2)))
    assert all(i.get("inactive") for i in infos) and not dones.any() and not rew.any()


def test_vec_env_same_seed_same_episode_any_slot():
    a = CrowdNavVecEnv(3, SMALL, seeds=[201, 202, 203], record=True)
    b = CrowdNavVecEnv(2, SMALL, seeds=[203, 201, 202], record=True)
    for env in (a, b):
        env.reset()
        while not env.all_inactive:
            env.step(np.tile([[0.3, 0.2]], (env.num_envs, 1)))
    ra = {r.seed: r for r in a.pop_records()}
    rb = {r.seed: r for r in b.pop_records()}
    assert set(ra) == set(rb) == {201, 202, 203}
    for s in ra:
        np.testing.assert_array_equal(ra[s].human_pos, rb[s].human_pos)
        np.testing.assert_array_equal(ra[s].rewards, rb[s].rewards)
        assert ra[s].outcome == rb[s].outcome


def test_vec_env_training_seeds_and_python_reward():
    env = CrowdNavVecEnv(2, SMALL, seed=3, reward=lambda inst, traj: float(inst["step"]))
    env.reset()
    s1 = env.world.seeds.copy()
    assert np.all(s1 >= 10_000_000)
    _, rew, _, _ = env.step(np.zeros((2, 2)))
    assert rew.tolist() == [1.0, 1.0]
    env2 = CrowdNavVecEnv(2, SMALL, seed=3)
    env2.reset()
    np.testing.assert_array_equal(env2.world.seeds, s1)
    env2.seed(4)
    env2.reset()
    assert not np.array_equal(env2.world.seeds, s1)
    assert env.get_attr("config")[0] is SMALL and env.env_is_wrapped(object) == [False, False]


def test_sb3_ppo_runs_on_the_vec_env(tmp_path):
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import configure

    env = CrowdNavVecEnv(2, SMALL, seed=0)
    model = PPO("MultiInputPolicy", env, n_steps=32, batch_size=32, n_epochs=1, seed=0,
                device="cpu", policy_kwargs={"net_arch": [16]})
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(64)
    assert model.num_timesteps >= 64
    act, _ = model.predict(env.reset(), deterministic=True)
    assert act.shape == (2, 2)


def test_terminal_observation_and_record_consistency():
    env = CrowdNavVecEnv(1, SMALL, seeds=[555], record=True)
    env.reset()
    while True:
        _, _, dones, infos = env.step(np.array([[0.8, 0.9]]))
        if dones[0]:
            break
    rec = env.pop_records()[0]
    term = infos[0]["terminal_observation"]
    np.testing.assert_allclose(term["robot_node"][:2], rec.robot_pos[-1], atol=1e-5)
    np.testing.assert_allclose(rec.robot_vel[1:], np.tile([0.8, 0.9], (rec.num_steps, 1))
                               / np.hypot(0.8, 0.9))
    np.testing.assert_allclose(np.diff(rec.robot_pos, axis=0), rec.robot_vel[1:] * 0.25, atol=1e-12)
    assert rec.robot_vel[0].tolist() == [0.0, 0.0]
    assert infos[0]["episode"]["l"] == rec.num_steps
    assert infos[0]["episode"]["r"] == pytest.approx(rec.rewards.sum(), abs=1e-4)
    assert rec.outcome == infos[0]["outcome"] and rec.seed == 555
