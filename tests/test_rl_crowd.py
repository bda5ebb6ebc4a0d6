"""Mixed crowd sizes in one vectorised env and the crowd-size curriculum (evonav.rl.crowd)."""

from __future__ import annotations

import numpy as np
import pytest

from evonav.rl.crowd import (CrowdSchedule, MixedCrowdVecEnv, curriculum_callback, find_mixed,
                             parse_schedule)
from evonav.sim.config import SimConfig


def test_spec_forms_agree_and_bad_specs_fail() -> None:
    a = parse_schedule("0:5;1000000:10;2000000:20")
    b = parse_schedule([{"from": 0, "humans": 5}, {"from": 1e6, "humans": {10: 1}},
                        {"from": 2_000_000, "humans": {"20": 1.0}}])
    assert a == b and a.final_human_num == 20 and a.max_human_num == 20
    assert parse_schedule(a.to_spec()) == a and parse_schedule(a.label()) == a
    assert [a.phase_at(s) for s in (0, 999_999, 1_000_000, 5_000_000)] == [0, 0, 1, 2]
    assert parse_schedule(None) is None and parse_schedule("") is None and parse_schedule([]) is None
    for bad in ("5:5", "0:5;0:10", "0:5;10:0", "0:5=-1", "0:"):
        with pytest.raises(ValueError):
            parse_schedule(bad)


def test_relative_starts_resolve_per_training_length() -> None:
    rel = parse_schedule("0:5;20%:10;40%:20")
    assert rel.relative and parse_schedule(rel.to_spec()) == rel == parse_schedule(rel.label())
    assert rel.to_spec()[1]["from"] == "20%"
    assert rel.resolve(3_000_000) == parse_schedule("0:5;600000:10;1200000:20")
    assert rel.resolve(800_000) == parse_schedule("0:5;160000:10;320000:20")
    absolute = parse_schedule("0:5;600000:10")
    assert absolute.resolve(10) is absolute
    # 20 % and 40 % of 2 steps round to 0 and 1: the later phase at step 0 wins
    assert rel.resolve(2) == parse_schedule("0:10;1:20")
    with pytest.raises(ValueError, match="resolve"):
        rel.phase_at(0)
    for bad in ("0:5;20%:10;900000:20", "0%:5;100%:20", "10%:5", "0:5;40%:10;20%:20"):
        with pytest.raises(ValueError):
            parse_schedule(bad)


def test_counts_split_num_envs_by_share() -> None:
    ph = parse_schedule("0:5=0.25,10=0.25,20=0.5").phases[0]
    assert ph.counts(16) == ((5, 4), (10, 4), (20, 8))
    assert sum(n for _, n in ph.counts(7)) == 7
    assert ph.counts(3) == ((5, 1), (10, 1), (20, 1))  # every size gets an env while envs last


def test_mixed_env_keeps_each_envs_crowd_size_across_resets() -> None:
    sched = parse_schedule("0:5=0.5,20=0.5")
    env = MixedCrowdVecEnv(SimConfig(human_num=5), 6, "crowdnav", 0, sched)
    from evonav.sim.env import CrowdNavVecEnv

    assert env.observation_space == CrowdNavVecEnv(1, SimConfig(max_human_num=20)).observation_space
    assert env.human_nums.tolist() == [5, 5, 5, 20, 20, 20]
    obs = env.reset()
    rng = np.random.default_rng(0)
    done_any = np.zeros(6, bool)
    for _ in range(220):  # longer than an episode: every env restarts at least once
        obs, rew, dones, infos = env.step(rng.uniform(-1, 1, (6, 2)).astype(np.float32))
        done_any |= dones
        assert (obs["visible_masks"].sum(1) <= env.human_nums).all()
        assert rew.shape == (6,) and len(infos) == 6
    assert done_any.all()
    assert [g.world.num_humans for g in env.groups] == [5, 20]
    assert env.human_nums.tolist() == [5, 5, 5, 20, 20, 20]
    # each group's humans really are there: at 20, more humans are seen than at 5 can be
    assert obs["visible_masks"][3:].sum() > 0


def test_group_streams_differ_and_follow_the_seed() -> None:
    sched = parse_schedule("0:5=0.5,10=0.5")
    a = MixedCrowdVecEnv(SimConfig(), 4, "crowdnav", 0, sched)
    b = MixedCrowdVecEnv(SimConfig(), 4, "crowdnav", 0, sched)
    c = MixedCrowdVecEnv(SimConfig(), 4, "crowdnav", 1, sched)
    oa, ob, oc = a.reset(), b.reset(), c.reset()
    assert all(np.array_equal(oa[k], ob[k]) for k in oa)
    assert not np.array_equal(oa["robot_node"], oc["robot_node"])
    seeds = [int(g.world.seeds[0]) for g in a.groups]
    assert seeds[0] != seeds[1]


def _model(schedule: CrowdSchedule, seed: int = 0):
    from stable_baselines3.common.vec_env import VecMonitor

    from evonav.rl.envs import finite_action_space
    from evonav.rl.policies import get_policy_config, wrap_env_for_policy
    from evonav.rl.train import build_model, get_algo_config

    pcfg = get_policy_config("crowdnav_laptop")
    acfg = get_algo_config({"preset": "ppo_laptop", "num_envs": 4, "n_steps": 32, "n_epochs": 1,
                            "n_minibatches": 2})
    env = MixedCrowdVecEnv(SimConfig(), 4, "crowdnav", seed, schedule)
    venv = wrap_env_for_policy(VecMonitor(finite_action_space(env)), pcfg)
    return build_model(acfg, pcfg, venv, seed=seed), env


class _Probe:
    """Records the env's crowd sizes at every env step of a learn() call."""

    def __init__(self) -> None:
        from stable_baselines3.common.callbacks import BaseCallback

        seen = self.seen = []

        class P(BaseCallback):
            def _on_step(self) -> bool:
                seen.append((int(self.model.num_timesteps),
                             tuple(find_mixed(self.model.get_env()).human_nums)))
                return True

        self.cb = P()


def test_curriculum_switches_at_update_boundaries() -> None:
    sched = parse_schedule("0:5;256:10;512:20")
    model, env = _model(sched)
    cb, probe = curriculum_callback(sched), _Probe()
    model.learn(640, callback=[cb, probe.cb])
    assert cb.switches == [(256, 1), (512, 2)]
    for steps, hs in probe.seen:  # num_timesteps after the step; the phase of its rollout
        want = 5 if steps <= 256 else 10 if steps <= 512 else 20
        assert set(hs) == {want}, (steps, hs)


def test_resumed_curriculum_continues_in_its_phase(tmp_path) -> None:
    """Saved after 512 env-steps, loaded into a fresh env (phase 0): the curriculum puts it in
    phase 2 (20 humans) before its first step, not back at 5 humans."""
    from stable_baselines3 import PPO

    sched = parse_schedule("0:5;256:10;512:20")
    model, _ = _model(sched)
    model.learn(512, callback=curriculum_callback(sched))
    model.save(tmp_path / "m.zip")
    fresh_model, fresh_env = _model(sched, seed=0)
    assert fresh_env.phase == 0
    resumed = PPO.load(tmp_path / "m.zip", env=fresh_model.get_env())
    assert resumed.num_timesteps == 512
    cb, probe = curriculum_callback(sched), _Probe()
    resumed.learn(128, callback=[cb, probe.cb], reset_num_timesteps=False)
    assert cb.switches == [(512, 2)]
    assert probe.seen and all(set(hs) == {20} for _, hs in probe.seen)


#: a tiny PPO for the train_candidate tests: updates of 128 env-steps
TINY_ALGO = {"preset": "ppo_laptop", "num_envs": 4, "n_steps": 32, "n_epochs": 1, "n_minibatches": 2}


def test_train_candidate_records_the_schedule(tmp_path) -> None:
    from evonav.rl.train import train_candidate
    from tests.rl_fakes import fake_env_factory

    r = train_candidate("crowdnav", TINY_ALGO, "crowdnav_laptop", SimConfig(human_num=5), 384, 0,
                        tmp_path, log_formats=(), save_model=False, crowd="0:5;256:20")
    assert r.ok, r.failure
    assert r.extra["crowd"] == parse_schedule("0:5;256:20").to_spec()
    assert r.extra["crowd_switches"] == [[256, 1]]
    with pytest.raises(ValueError, match="crowd"):
        train_candidate("crowdnav", TINY_ALGO, "crowdnav_laptop", None, 64, 0, tmp_path / "x",
                        env_factory=fake_env_factory, crowd="0:5")


def test_train_candidate_resolves_a_relative_schedule_for_its_length(tmp_path) -> None:
    from evonav.rl.train import train_candidate

    r = train_candidate("crowdnav", TINY_ALGO, "crowdnav_laptop", SimConfig(human_num=5), 512, 0,
                        tmp_path, log_formats=(), save_model=False, crowd="0:5;50%:20")
    assert r.ok, r.failure
    assert r.extra["crowd"] == parse_schedule("0:5;50%:20").to_spec()  # as given (run keys)
    assert r.extra["crowd_resolved"] == parse_schedule("0:5;256:20").to_spec()
    assert r.extra["crowd_switches"] == [[256, 1]]


# ------------------------------------------------------------------ params -> configs -> tasks
def test_crowd_reaches_every_training_config_and_changes_keys_only_when_set() -> None:
    from evonav.params import load_preset
    from evonav.rl.protocol import config_from_params, run_key
    from evonav.rl.protocol_plan import Method
    from evonav.rl.workers import TrainTask
    from evonav.search.refine import config_from_group
    from evonav.search.reward_design import training_config

    spec = parse_schedule("0:5;1000:20").to_spec()
    t = TrainTask(task_id="t", reward="crowdnav", algo="ppo_paper", policy="crowdnav_paper",
                  sim={"human_num": 5}, steps=100, seed=0, outdir="x")
    tc = TrainTask(**{**t.__dict__, "crowd": "0:5;1000:20"})
    assert t.fingerprint() == TrainTask(**{**t.__dict__, "crowd": None}).fingerprint()
    assert tc.fingerprint() != t.fingerprint() and tc.crowd == spec
    assert "crowd" not in t.train_kwargs() and tc.train_kwargs()["crowd"] == spec
    with pytest.raises(ValueError):
        TrainTask(**{**t.__dict__, "crowd": "0:5;0:20"})

    p = load_preset("laptop")
    assert p["stage3"]["crowd"] and p["final_eval"]["crowd"] is None  # the laptop default (issue 25)
    p["stage3"]["crowd"] = None  # unset: keys as before the option
    m = Method("crowdnav", "CrowdNav++", "builtin:crowdnav", "crowdnav_laptop")
    base = config_from_params(p)
    assert base.train_crowd is None and "train_crowd" not in base.recipe(m)
    q = {**p, "stage3": {**p["stage3"], "crowd": "0:5;1000:20"}}
    on = config_from_params(q)  # final_eval takes its recipe group's crowd
    assert on.train_crowd == spec and on.recipe(m)["train_crowd"] == spec
    assert run_key(on, "d", m, "random", 1000, "c") != run_key(base, "d", m, "random", 1000, "c")
    kw = dict(algo="ppo_laptop", policy="crowdnav_laptop", horizon_steps=None)
    assert config_from_group(q, "stage3", **kw).crowd == spec
    assert "crowd" not in config_from_group(p, "stage3", **kw).fingerprint()
    assert config_from_group(q, "stage3", **kw).fingerprint() != \
        config_from_group(p, "stage3", **kw).fingerprint()
    for stage in ("eureka", "card"):  # the reward-design baselines train with Stage III's recipe
        assert training_config(q, stage, "random").crowd == spec
        assert "crowd" not in training_config(p, stage, "random").fingerprint()
    bad = {**p, "stage3": {**p["stage3"], "crowd": "5:5"}}
    with pytest.raises(ValueError, match="stage3.crowd"):
        config_from_group(bad, "stage3", **kw)


def test_crowd_schedule_runs_in_a_confined_worker(tmp_path) -> None:
    from evonav.rl.workers import TrainTask, run_trainings

    t = TrainTask(task_id="c", reward="crowdnav",
                  algo={"preset": "ppo_laptop", "num_envs": 4, "n_steps": 32, "n_epochs": 1,
                        "n_minibatches": 2},
                  policy="crowdnav_laptop", sim={"human_num": 5}, steps=384, seed=0,
                  outdir=str(tmp_path / "c"), options={"log_formats": [], "save_model": False},
                  crowd="0:5;256:10")
    r = run_trainings([t], max_workers=1, checkpoint_dir=tmp_path / "ckpt", timeout_s=300)["c"]
    assert r.ok, r.failure
    assert r.extra["crowd"] == t.crowd and r.extra["crowd_switches"] == [[256, 1]]
