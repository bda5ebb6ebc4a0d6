"""The flat observation option (evonav.rl.flatobs): the layout round-trips, the flat extractor is the
dict extractor (same weights -> bit-identical features and actions), a flat training gives the
dict training's weights and evaluates through the project's evaluation path, and the default
(false) leaves run keys, fingerprints and the saved model's policy spec as they were.

Exact equality (``torch.equal``), not a tolerance: the flat path only slices and reshapes, and
every layer sees the same float32 values in the same order, so nothing is rounded differently."""

from __future__ import annotations

import hashlib
import json
import zipfile

import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from evonav.rl.flatobs import FlatObsVecEnv, ObsLayout, model_layout
from evonav.rl.policies import (LAPTOP_WIDTHS, PAPER_WIDTHS, CrowdAttnExtractor, RobotHistoryWrapper,
                                get_policy_config, policy_spec)
from evonav.sim.config import SimConfig
from evonav.sim.env import observation_space
from tests.rl_fakes import FakeCrowdVecEnv, fake_env_factory


def _history_space(k: int = 4) -> spaces.Dict:
    return RobotHistoryWrapper(FakeCrowdVecEnv(2), k).observation_space


def _batch(space: spaces.Dict, n: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    out = {k: rng.normal(0, 3, (n, *s.shape)).astype(np.float32) for k, s in space.spaces.items()}
    m = (rng.random((n, space["visible_masks"].shape[0])) < 0.3).astype(np.float32)
    m[0], m[1] = 0.0, 1.0  # nobody / everybody detected
    out["visible_masks"] = m
    out["spatial_edges"][m == 0] = 15.0
    out["detected_human_num"] = m.sum(1, keepdims=True)
    return out


# ------------------------------------------------------------------------------------ layout
def test_laptop_layout_order_and_slices() -> None:
    lay = ObsLayout.from_space(_history_space())
    assert lay.describe() == ["detected_human_num [0:1] (1,)", "robot_history [1:37] (36,)",
                              "robot_node [37:44] (7,)", "spatial_edges [44:284] (20, 12)",
                              "temporal_edges [284:286] (2,)", "visible_masks [286:306] (20,)"]
    flat = lay.flat_space()
    assert flat == spaces.flatten_space(_history_space()) and flat.dtype == np.float32
    assert ObsLayout.from_space(observation_space(SimConfig())).size == 270


@pytest.mark.parametrize("space", [observation_space(SimConfig()), _history_space(3)],
                         ids=["sim", "history"])
def test_flatten_unflatten_round_trip_matches_gymnasium(space: spaces.Dict) -> None:
    lay = ObsLayout.from_space(space)
    obs = _batch(space, 5)
    x = lay.flatten(obs)
    assert x.dtype == np.float32 and x.shape == (5, lay.size)
    for i in range(5):  # row by row: gymnasium's own flatten / unflatten, same order
        row = {k: v[i] for k, v in obs.items()}
        assert np.array_equal(x[i], spaces.flatten(space, row))
        assert np.array_equal(x[i], lay.flatten_one(row))
        back = spaces.unflatten(space, x[i])
        assert all(np.array_equal(back[k], row[k]) for k in space.spaces)
    back = lay.unflatten(x)
    assert list(back) == list(space.spaces)
    assert all(np.array_equal(back[k], obs[k]) for k in obs)
    tb = lay.unflatten(th.as_tensor(x))  # the torch views the extractor uses
    assert all(th.equal(tb[k], th.as_tensor(obs[k])) for k in obs)
    with pytest.raises(ValueError, match="spatial_edges"):  # e.g. another max_human_num
        lay.flatten({**obs, "spatial_edges": obs["spatial_edges"][:, :10]})
    # float64 input is cast to float32 as gymnasium does
    x64 = lay.flatten({k: v.astype(np.float64) for k, v in obs.items()})
    assert x64.dtype == np.float32 and np.array_equal(x64, x)


def test_layout_json_round_trip_and_bad_input() -> None:
    lay = ObsLayout.from_space(_history_space())
    js = json.loads(json.dumps(lay.to_json()))
    assert ObsLayout.from_json(js) == lay
    for bad in ([], [["a", [0], 0.0, 1.0]], [["a", [2], "x", 1.0]], "robot_node",
                [["b", [1], 0, 1], ["a", [1], 0, 1]]):
        with pytest.raises(ValueError):
            ObsLayout.from_json(bad)
    with pytest.raises(ValueError):  # per-element bounds are not a per-key layout
        ObsLayout.from_space(spaces.Dict({"a": spaces.Box(np.zeros(2, np.float32),
                                                          np.array([1, 2], np.float32))}))


def test_flat_vecenv_matches_dict_env_including_terminal_observation() -> None:
    ref = RobotHistoryWrapper(FakeCrowdVecEnv(3, seed=1, horizon=5), 4)
    flat = FlatObsVecEnv(RobotHistoryWrapper(FakeCrowdVecEnv(3, seed=1, horizon=5), 4))
    lay = flat.layout
    assert flat.observation_space.shape == (lay.size,)
    assert np.array_equal(flat.reset(), lay.flatten(ref.reset()))
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(12):
        a = rng.uniform(-1, 1, (3, 2)).astype(np.float32)
        o1, r1, d1, i1 = ref.step(a)
        o2, r2, d2, i2 = flat.step(a)
        assert np.array_equal(o2, lay.flatten(o1)) and np.array_equal(r1, r2) and np.array_equal(d1, d2)
        for i in np.flatnonzero(d1):
            t1, t2 = i1[i]["terminal_observation"], i2[i]["terminal_observation"]
            assert t2.shape == (lay.size,) and np.array_equal(t2, lay.flatten_one(t1))
            ended += 1
    assert ended > 0


# -------------------------------------------------------------------------------- extractor
@pytest.mark.parametrize("widths", [LAPTOP_WIDTHS, PAPER_WIDTHS], ids=["laptop", "paper"])
@pytest.mark.parametrize("impl", ["fast", "reference"])
def test_flat_extractor_is_the_dict_extractor(widths, impl: str) -> None:
    space = _history_space()
    lay = ObsLayout.from_space(space)
    th.manual_seed(0)
    ref = CrowdAttnExtractor(space, widths, impl=impl)
    flat = CrowdAttnExtractor(lay.flat_space(), widths, impl=impl, layout=lay.to_json())
    flat.load_state_dict(ref.state_dict())  # the same parameter names and shapes (strict)
    obs = _batch(space, 24)
    x = th.as_tensor(lay.flatten(obs))
    f_ref = ref({k: th.as_tensor(v) for k, v in obs.items()})
    f_flat = flat(x)
    assert th.equal(f_ref, f_flat)
    f_flat.sum().backward()
    f_ref.sum().backward()
    assert all(th.equal(a.grad, b.grad) for a, b in zip(ref.parameters(), flat.parameters()))


@pytest.mark.parametrize("pol", ["crowdnav_laptop", "proxy_a2c"])
def test_flat_policy_gives_the_same_actions(pol: str) -> None:
    from stable_baselines3.common.policies import ActorCriticPolicy, MultiInputActorCriticPolicy

    cfg = get_policy_config(pol)
    space = _history_space() if cfg.recurrence == "framestack" else FakeCrowdVecEnv(2).observation_space
    lay = ObsLayout.from_space(space)
    act = spaces.Box(-10.0, 10.0, (2,), np.float32)
    name, kw = policy_spec(cfg)
    fname, fkw = policy_spec(cfg, lay)
    assert (name, fname) == ("MultiInputPolicy", "MlpPolicy") and "layout" not in kw["features_extractor_kwargs"]
    kw.pop("optimizer_kwargs", None), fkw.pop("optimizer_kwargs", None)  # fused Adam: irrelevant here
    p_dict = MultiInputActorCriticPolicy(space, act, lambda _: 1e-3, **kw)
    p_flat = ActorCriticPolicy(lay.flat_space(), act, lambda _: 1e-3, **fkw)
    p_flat.load_state_dict(p_dict.state_dict())
    obs = _batch(space, 16, seed=3)
    with th.no_grad():
        a1, v1, lp1 = p_dict(p_dict.obs_to_tensor(obs)[0], deterministic=True)
        a2, v2, lp2 = p_flat(p_flat.obs_to_tensor(lay.flatten(obs))[0], deterministic=True)
    assert th.equal(a1, a2) and th.equal(v1, v2) and th.equal(lp1, lp2)


# ---------------------------------------------------------------------- training + evaluation
@pytest.mark.parametrize("pol", ["crowdnav_laptop_gru", "dsrnn_laptop"])
def test_flat_training_gives_the_dict_weights(tmp_path, pol: str) -> None:
    from evonav.rl.train import load_model, train_candidate

    algo = {"preset": "ppo_laptop", "num_envs": 2, "n_steps": 16, "n_epochs": 1, "n_minibatches": 2}
    sd = {}
    for flat in (False, True):
        r = train_candidate("crowdnav", algo, pol, None, 64, 0, tmp_path / str(flat),
                            env_factory=fake_env_factory, log_formats=(), flat_obs=flat)
        assert r.ok, r.failure
        assert r.extra["obs_layout"] == ("flat" if flat else "dict")
        m = load_model(r.model_path, pol)
        assert isinstance(m.observation_space, spaces.Box if flat else spaces.Dict)
        sd[flat] = m.policy.state_dict()
    assert sd[False].keys() == sd[True].keys()
    assert all(th.equal(sd[False][k], sd[True][k]) for k in sd[False])


def test_tiny_flat_training_on_the_simulator_evaluates_like_dict(tmp_path) -> None:
    """crowdnav_laptop (framestack) on the real simulator: the flat training ends with the dict
    training's weights, and the flat model runs through load_policy / evaluate_model (the
    direct path and SB3's predict) with the dict model's episodes."""
    from evonav.rl.evaluate import SB3RobotPolicy, evaluate_model, load_policy
    from evonav.rl.train import train_candidate

    sim = SimConfig(human_num=5)
    algo = {"preset": "ppo_laptop", "num_envs": 4, "n_steps": 32, "n_epochs": 1, "n_minibatches": 2}
    res = {f: train_candidate("crowdnav", algo, "crowdnav_laptop", sim, 128, 0, tmp_path / str(f),
                              log_formats=(), flat_obs=f) for f in (False, True)}
    assert all(r.ok for r in res.values())
    pols = {f: load_policy(r.model_path, "crowdnav_laptop") for f, r in res.items()}
    assert pols[False].layout is None and pols[True].layout is not None and pols[True].direct
    sd0, sd1 = (pols[f].model.policy.state_dict() for f in (False, True))
    assert all(th.equal(sd0[k], sd1[k]) for k in sd0)
    seeds = [300_000, 300_001, 300_002]
    ep = {f: evaluate_model(p, seeds, sim, horizon_steps=30)[0] for f, p in pols.items()}
    assert ep[False].equals(ep[True])
    # SB3's predict (the recurrent policies' path) on flat input is predict on Dict input (with
    # 3 rows it is not the direct path's padded 16: see SB3RobotPolicy.MIN_ROWS)
    pred = {f: evaluate_model(SB3RobotPolicy(p.model, "crowdnav_laptop", direct=False), seeds, sim,
                              horizon_steps=30)[0] for f, p in pols.items()}
    assert pred[False].equals(pred[True])


def test_eval_callback_during_a_flat_training_sees_the_dict_curve(tmp_path) -> None:
    """The in-training evaluation (evonav.rl.monitor) runs on the flat training model as is."""
    from evonav.rl.monitor import make_eval_callback
    from evonav.rl.train import resolve_sim_config, train_candidate

    sim = resolve_sim_config({"human_num": 2, "max_human_num": 20, "time_limit": 3.0})
    algo = {"preset": "ppo_laptop", "num_envs": 2, "n_steps": 64, "n_minibatches": 2}
    rows = {}
    for flat in (False, True):
        cb = make_eval_callback([3_000_000], sim, get_policy_config("crowdnav_laptop"), every=200)
        r = train_candidate("crowdnav", algo, "crowdnav_laptop", None, 256, 0, tmp_path / str(flat),
                            env_factory=fake_env_factory, log_formats=(), callbacks=[cb], flat_obs=flat)
        assert r.ok
        rows[flat] = [{k: v for k, v in row.items() if k not in ("wall_s", "cpu_s")} for row in cb.rows]
    assert len(rows[True]) >= 2 and json.dumps(rows[False]) == json.dumps(rows[True])  # NaN == NaN


def test_safe_load_refuses_a_flat_model_whose_layout_does_not_fit(tmp_path) -> None:
    from evonav.rl.safe_load import UnsafeModelError
    from evonav.rl.train import load_model, train_candidate

    r = train_candidate("crowdnav", {"preset": "a2c_proxy", "num_envs": 2}, "proxy_a2c", None, 20, 0,
                        tmp_path / "m", env_factory=fake_env_factory, log_formats=(), flat_obs=True)
    m = load_model(r.model_path, "proxy_a2c")
    assert model_layout(m) == ObsLayout.from_space(FakeCrowdVecEnv(2).observation_space)
    with zipfile.ZipFile(r.model_path) as zf:
        files = {n: zf.read(n) for n in zf.namelist()}
    data = json.loads(files["data"])
    data["policy_kwargs"]["features_extractor_kwargs"]["layout"][0][1] = [2]  # 1 more column
    files["data"] = json.dumps(data).encode()
    bad = tmp_path / "bad.zip"
    with zipfile.ZipFile(bad, "w") as zf:
        for n, b in files.items():
            zf.writestr(n, b)
    with pytest.raises(UnsafeModelError, match="does not match its layout"):
        load_model(bad, "proxy_a2c")


# --------------------------------------------------------------------------- default unchanged
def test_default_leaves_run_keys_and_fingerprints_unchanged() -> None:
    """Pinned values computed with the code before the option existed (commit c70f234)."""
    from evonav.params import load_preset
    from evonav.rl.protocol import Method, ProtocolConfig, config_from_params, run_key
    from evonav.rl.workers import TrainTask
    from evonav.search.refine import RefineConfig, config_from_group
    from evonav.stages._common import fingerprint

    cfg = ProtocolConfig(train_seeds=(1000, 1001), train_steps=1000, algo="ppo_paper",
                         train_human_num=5, human_nums=(5, 20), episodes=10)
    for pol, key in (("crowdnav_paper", "e1419dc726188a07"), ("dsrnn_paper", "1d2bc4b686424825")):
        m = Method(key="crowdnav", label="CrowdNav++", reward="builtin:crowdnav", policy=pol)
        assert run_key(cfg, "0123456789abcdef", m, "random", 1000, "fixedcode") == key
    t = TrainTask(task_id="t", reward="crowdnav", algo="ppo_paper", policy="crowdnav_paper",
                  sim={"human_num": 5}, steps=100, seed=0, outdir="x")
    assert t.fingerprint() == "7f490bf779976aaebc24f713ad412e2956d0aa06e65b487435ea6f46663e0428"
    assert "flat_obs" not in t.train_kwargs()
    flat_t = TrainTask(**{**t.__dict__, "flat_obs": True})
    assert flat_t.fingerprint() != t.fingerprint() and flat_t.train_kwargs()["flat_obs"] is True
    rc = RefineConfig(stage="stage3", algo="ppo_paper", policy="crowdnav_paper")
    # issue 27 put the keep rule and Stage II's outcome horizon in the fingerprint on purpose (they
    # change search results); without those keys it is the pin from before the flat_obs option
    new27 = ("keep_rule", "keep_z", "keep_seed_sd", "outcome_horizon")
    fp = rc.fingerprint()
    assert set(new27) <= set(fp)
    pre27 = {k: v for k, v in fp.items() if k not in new27}
    assert hashlib.sha256(json.dumps(pre27, sort_keys=True).encode()).hexdigest()[:16] \
        == "69019d9432cfbea8"
    for preset in ("smoke", "laptop", "workstation", "paper"):
        p = load_preset(preset)
        old = json.loads(json.dumps(p))  # the params as they were before the key existed
        for g in ("stage2", "stage3"):
            assert p[g]["flat_obs"] is False
            old[g].pop("flat_obs")
        on = json.loads(json.dumps(p))
        on["stage2"]["flat_obs"] = on["stage3"]["flat_obs"] = True
        for q in (old, on):  # speed only: neither the stage fingerprints nor the run keys move
            assert fingerprint(q, ["stage2", "stage3"]) == fingerprint(p, ["stage2", "stage3"])
            a, b = config_from_params(p), config_from_params(q)
            assert run_key(a, "d", Method("x", "x", "builtin:crowdnav", "crowdnav_laptop"), "random",
                           1000, "c") == run_key(b, "d", Method("x", "x", "builtin:crowdnav",
                                                                "crowdnav_laptop"), "random", 1000, "c")
            ra = config_from_group(p, "stage3", algo="ppo_laptop", policy="crowdnav_laptop",
                                   horizon_steps=None)
            rb = config_from_group(q, "stage3", algo="ppo_laptop", policy="crowdnav_laptop",
                                   horizon_steps=None)
            assert ra.fingerprint() == rb.fingerprint()
        assert config_from_params(on).flat_obs is True
        from evonav.search.reward_design import training_config  # Eureka / CARD: stage3's recipe

        assert training_config(on, "eureka", "random").flat_obs is True
        assert training_config(on, "card", "random").fingerprint() == \
            training_config(p, "card", "random").fingerprint()
    bad = load_preset("smoke")
    bad["stage3"]["flat_obs"] = "yes"
    with pytest.raises(ValueError, match="flat_obs"):
        config_from_params(bad)
