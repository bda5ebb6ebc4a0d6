"""bf16 autocast of the attention extractor (evonav.rl.precision, the ``bf16`` param).

- On the same weights, the bf16 forward is close to float32 (stated tolerance below), returns
  float32 features and float32 gradients, and really runs in bf16 (not bit-equal).
- Off is bit-identical to the code before the option: features, gradients and the weights after
  a tiny training (:func:`pin_values` / :func:`digests`) equal those of the code of commit
  a91f877, computed in the same run on the same machine (exact equality holds on any CPU), and
  the digests pinned for this machine's kernel key in ``tests/fixtures/fp32_pins.json``
  (:mod:`tests.fp32_pins`; another kernel key is skipped with the reason).
- A tiny bf16 training runs end to end on the simulator; its saved model is float32 and evaluates
  through the project's evaluation path, which runs in float32 even on a bf16 model.
- Run keys and fingerprints: unchanged when off (pinned), different when on.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import torch as th

from evonav.rl.policies import LAPTOP_WIDTHS, PAPER_WIDTHS, CrowdAttnExtractor, RobotHistoryWrapper
from tests.rl_fakes import FakeCrowdVecEnv, fake_env_factory

#: bf16 keeps 8 significant bits (relative rounding 2**-9): features agree with float32 to this
#: fraction of their largest magnitude (measured: 0.4 %).
FEATURE_TOL = 0.02


@pytest.fixture(autouse=True)
def _one_thread():
    n = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(n)


def _space():
    return RobotHistoryWrapper(FakeCrowdVecEnv(2), 4).observation_space


def _obs(n: int = 64, seed: int = 0) -> dict[str, th.Tensor]:
    space = _space()
    rng = np.random.default_rng(seed)
    out = {k: rng.normal(0, 3, (n, *s.shape)).astype(np.float32) for k, s in space.spaces.items()}
    m = (rng.random((n, 20)) < 0.3).astype(np.float32)
    m[0], m[1] = 0.0, 1.0  # nobody / everybody detected
    out["visible_masks"] = m
    out["spatial_edges"][m == 0] = 15.0
    out["detected_human_num"] = m.sum(1, keepdims=True)
    return {k: th.as_tensor(v) for k, v in out.items()}


def _features_and_grads(ex: CrowdAttnExtractor, obs) -> tuple[th.Tensor, th.Tensor]:
    ex.zero_grad()
    f = ex(obs)
    (f * th.linspace(-1, 1, f.shape[1])).sum().backward()
    return f.detach(), th.cat([p.grad.reshape(-1) for p in ex.parameters()])


def digests(vals: dict[str, np.ndarray]) -> dict[str, str]:
    """SHA-256 of each array's shape, dtype and bytes (exact equality, small fixture)."""
    return {k: hashlib.sha256(f"{v.shape}{v.dtype}".encode() + np.ascontiguousarray(v).tobytes())
            .hexdigest() for k, v in vals.items()}


def pin_values() -> dict[str, np.ndarray]:
    """What the off-path is pinned on (no argument the old code lacks)."""
    from evonav.rl.train import train_candidate

    out = {}
    for name, w in (("laptop", LAPTOP_WIDTHS), ("paper", PAPER_WIDTHS)):
        th.manual_seed(0)
        f, g = _features_and_grads(CrowdAttnExtractor(_space(), w), _obs())
        out[f"{name}_features"], out[f"{name}_grads"] = f.numpy(), g.numpy()
    import tempfile

    from evonav.rl.train import load_model

    with tempfile.TemporaryDirectory() as d:
        algo = {"preset": "ppo_laptop", "num_envs": 2, "n_steps": 32, "n_minibatches": 2}
        r = train_candidate("crowdnav", algo, "crowdnav_laptop", None, 128, 0, d,
                            env_factory=fake_env_factory, log_formats=())
        assert r.ok
        sd = load_model(r.model_path, "crowdnav_laptop").policy.state_dict()
        out["trained_weights"] = np.concatenate([v.numpy().ravel() for v in sd.values()])
    return out


# ---------------------------------------------------------------------------- numerics
@pytest.mark.parametrize("widths", [LAPTOP_WIDTHS, PAPER_WIDTHS], ids=["laptop", "paper"])
@pytest.mark.parametrize("impl", ["fast", "reference"])
def test_bf16_forward_is_close_to_fp32_on_the_same_weights(widths, impl: str) -> None:
    th.manual_seed(0)
    ex = CrowdAttnExtractor(_space(), widths, impl=impl)
    obs = _obs()
    f32, g32 = _features_and_grads(ex, obs)
    ex.autocast_dtype = th.bfloat16
    f16, g16 = _features_and_grads(ex, obs)
    assert f16.dtype == th.float32 and g16.dtype == th.float32
    assert all(p.dtype == th.float32 for p in ex.parameters())
    assert not th.equal(f16, f32)  # it did run in bf16
    assert float((f16 - f32).abs().max()) <= FEATURE_TOL * float(f32.abs().max())
    cos = float(th.nn.functional.cosine_similarity(g16, g32, dim=0))
    assert cos > 0.99, cos
    ex.autocast_dtype = None
    assert th.equal(_features_and_grads(ex, obs)[0], f32)


def test_bf16_policy_heads_stay_fp32_and_evaluation_runs_fp32() -> None:
    """The PPO policy: actions / values / log-probs close, log-std float32; full_precision (the
    evaluation path) gives exactly the float32 outputs and restores bf16 afterwards."""
    from stable_baselines3 import PPO

    from evonav.rl.policies import policy_spec, wrap_env_for_policy
    from evonav.rl.policies import get_policy_config as gpc
    from evonav.rl.precision import BF16, FP32, full_precision, precision_of, set_bf16

    env = wrap_env_for_policy(FakeCrowdVecEnv(2), gpc("crowdnav_laptop"))
    pol, kw = policy_spec(gpc("crowdnav_laptop"))
    p = PPO(pol, env, policy_kwargs=kw, seed=0, device="cpu").policy
    obs = _obs(32)
    act = th.zeros(32, 2)
    with th.no_grad():
        v32, lp32, _ = p.evaluate_actions(obs, act)
        assert set_bf16(p, True) == 1 and precision_of(p) == BF16
        v16, lp16, _ = p.evaluate_actions(obs, act)
        with full_precision(p):
            assert precision_of(p) == FP32
            v, lp, _ = p.evaluate_actions(obs, act)
        assert precision_of(p) == BF16
    assert th.equal(v, v32) and th.equal(lp, lp32)
    assert v16.dtype == lp16.dtype == p.log_std.dtype == th.float32
    assert not th.equal(v16, v32)
    assert float((v16 - v32).abs().max()) < 0.05 and float((lp16 - lp32).abs().max()) < 0.05


# ---------------------------------------------------------------------- off = as before
def test_off_is_bit_identical_to_the_code_before_the_option() -> None:
    """Same run, same machine: the current code (option off) against commit a91f877's code."""
    from tests.fp32_pins import BEFORE, old_code_digests

    try:
        old = old_code_digests()
    except RuntimeError as e:
        if "git archive" in str(e):
            pytest.skip(f"commit {BEFORE} is not in this checkout ({e}); the pinned test still runs")
        raise
    got = digests(pin_values())
    assert sorted(got) == sorted(old)
    for k in got:
        assert got[k] == old[k], k


def test_off_matches_the_pins_for_this_kernel_key() -> None:
    from evonav.kernels import kernel_key
    from tests.fp32_pins import load_pins

    key, pins = kernel_key(), load_pins()
    if key not in pins:
        pytest.skip(f"no float32 pins for kernel key {key!r} (pinned: {sorted(pins)}); other "
                    "kernels may round differently: add them with `python -m tests.fp32_pins`")
    got = digests(pin_values())
    want = pins[key]["sha256"]
    assert sorted(got) == sorted(want)
    for k in got:
        assert got[k] == want[k], k


# ---------------------------------------------------------------- end to end, evaluation
def test_bf16_training_saves_a_float32_model_with_the_same_spec(tmp_path) -> None:
    import zipfile

    from evonav.rl.precision import FP32, precision_of
    from evonav.rl.train import load_model, train_candidate

    algo = {"preset": "ppo_laptop", "num_envs": 2, "n_steps": 32, "n_minibatches": 2}
    res = {b: train_candidate("crowdnav", algo, "crowdnav_laptop", None, 128, 0, tmp_path / str(b),
                              env_factory=fake_env_factory, log_formats=(), bf16=b)
           for b in (False, True)}
    assert all(r.ok for r in res.values())
    assert res[False].extra["precision"] == "fp32" and res[True].extra["precision"] == "bf16-autocast"
    specs = {}
    for b, r in res.items():  # the saved model's policy spec is the float32 model's
        with zipfile.ZipFile(r.model_path) as zf:
            specs[b] = json.loads(zf.read("data"))["policy_kwargs"]
    assert specs[True] == specs[False]
    m = {b: load_model(r.model_path, "crowdnav_laptop").policy for b, r in res.items()}
    assert precision_of(m[True]) == FP32
    assert all(p.dtype == th.float32 for p in m[True].parameters())
    sd0, sd1 = m[False].state_dict(), m[True].state_dict()
    assert sd0.keys() == sd1.keys() and not all(th.equal(sd0[k], sd1[k]) for k in sd0)


def test_tiny_bf16_training_on_the_simulator_evaluates(tmp_path) -> None:
    """crowdnav_laptop on the real simulator with bf16; the model evaluates through
    load_policy / evaluate_model, and that path is float32 also on a model whose extractor
    autocasts (the in-training evaluation curve): the same episodes either way."""
    from evonav.rl.evaluate import SB3RobotPolicy, evaluate_model, load_policy
    from evonav.rl.precision import set_bf16
    from evonav.rl.train import train_candidate
    from evonav.sim.config import SimConfig

    sim = SimConfig(human_num=5)
    algo = {"preset": "ppo_laptop", "num_envs": 4, "n_steps": 32, "n_epochs": 1, "n_minibatches": 2}
    r = train_candidate("crowdnav", algo, "crowdnav_laptop", sim, 128, 0, tmp_path, log_formats=(),
                        bf16=True)
    assert r.ok and r.extra["precision"] == "bf16-autocast" and r.env_steps >= 128
    pol = load_policy(r.model_path, "crowdnav_laptop")
    seeds = [300_000, 300_001, 300_002]
    ref = {d: evaluate_model(SB3RobotPolicy(pol.model, "crowdnav_laptop", direct=d), seeds, sim,
                             horizon_steps=30)[0] for d in (True, False)}
    assert len(ref[True]) == 3 and ref[True]["outcome"].notna().all()
    set_bf16(pol.model.policy, True)
    for d in (True, False):
        ep, _ = evaluate_model(SB3RobotPolicy(pol.model, "crowdnav_laptop", direct=d), seeds, sim,
                               horizon_steps=30)
        assert ep.equals(ref[d])


def test_bf16_on_dsrnn_trains_fp32_and_says_so(tmp_path) -> None:
    from evonav.rl.train import train_candidate

    r = train_candidate("crowdnav", {"preset": "ppo_laptop", "num_envs": 2, "n_steps": 16,
                                     "n_minibatches": 2}, "dsrnn_laptop", None, 32, 0, tmp_path,
                        env_factory=fake_env_factory, log_formats=(), save_model=False, bf16=True)
    assert r.ok and r.extra["precision"] == "fp32" and "attention extractor" in r.extra["bf16_skipped"]
    with pytest.raises(ValueError, match="bf16"):
        train_candidate("crowdnav", "ppo_laptop", "crowdnav_laptop", None, 32, 0, tmp_path / "x",
                        env_factory=fake_env_factory, bf16="yes")


def test_bf16_training_in_a_confined_worker(tmp_path) -> None:
    """The stages' path: a TrainTask with bf16 in a confined worker process (the sandbox limits
    must not stop torch's bf16 kernels); the checkpoint records the flag."""
    from evonav.rl.workers import TrainTask, load_checkpoint, run_trainings

    t = TrainTask(task_id="b", reward="crowdnav", algo={"preset": "ppo_laptop", "num_envs": 2,
                                                         "n_steps": 32, "n_minibatches": 2},
                  policy="crowdnav_laptop", sim=None, steps=64, seed=0, outdir=str(tmp_path / "b"),
                  options={"log_formats": []}, bf16=True)
    out = run_trainings([t], max_workers=1, checkpoint_dir=tmp_path / "ckpt",
                        env_factory=fake_env_factory, timeout_s=120)
    r = out["b"]
    assert r.ok, r.failure
    assert r.extra["precision"] == "bf16-autocast" and "process_limits" in r.extra
    assert load_checkpoint(tmp_path / "ckpt", t) is not None
    assert load_checkpoint(tmp_path / "ckpt", TrainTask(**{**t.__dict__, "bf16": False})) is None


# ------------------------------------------------------------------- keys and fingerprints
def test_run_keys_and_fingerprints_unchanged_when_off_and_changed_when_on() -> None:
    """Pinned values computed with the code before the option existed (commit a91f877)."""
    from evonav.params import load_preset
    from evonav.rl.protocol import Method, ProtocolConfig, config_from_params, run_key
    from evonav.rl.workers import TrainTask
    from evonav.search.refine import RefineConfig, config_from_group
    from evonav.search.reward_design import training_config
    from evonav.stages._common import fingerprint

    lap = Method("x", "x", "builtin:crowdnav", "crowdnav_laptop")
    ds = Method("d", "d", "builtin:crowdnav_nopred", "dsrnn_laptop")
    cfg = ProtocolConfig(train_seeds=(1000, 1001), train_steps=1000, algo="ppo_paper",
                         train_human_num=5, human_nums=(5, 20), episodes=10)
    m = Method(key="crowdnav", label="CrowdNav++", reward="builtin:crowdnav", policy="crowdnav_paper")
    assert run_key(cfg, "0123456789abcdef", m, "random", 1000, "fixedcode") == "e1419dc726188a07"
    on = ProtocolConfig(**{**cfg.__dict__, "bf16": True})
    assert run_key(on, "0123456789abcdef", m, "random", 1000, "fixedcode") != "e1419dc726188a07"
    assert run_key(on, "d", ds, "random", 1000, "c") == run_key(cfg, "d", ds, "random", 1000, "c")
    t = TrainTask(task_id="t", reward="crowdnav", algo="ppo_paper", policy="crowdnav_paper",
                  sim={"human_num": 5}, steps=100, seed=0, outdir="x")
    assert t.fingerprint() == "7f490bf779976aaebc24f713ad412e2956d0aa06e65b487435ea6f46663e0428"
    assert "bf16" not in t.train_kwargs()
    t16 = TrainTask(**{**t.__dict__, "bf16": True})
    assert t16.fingerprint() != t.fingerprint() and t16.train_kwargs()["bf16"] is True
    rc = RefineConfig(stage="stage3", algo="ppo_paper", policy="crowdnav_paper")

    def h(d) -> str:
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]

    # issue 27 put the keep rule and Stage II's outcome horizon in the fingerprint on purpose (they
    # change search results); without those keys it is the pin from before the bf16 option
    new27 = ("keep_rule", "keep_z", "keep_seed_sd", "outcome_horizon")

    def pre27(d: dict) -> dict:
        assert set(new27) <= set(d)
        return {k: v for k, v in d.items() if k not in new27}

    assert h(pre27(rc.fingerprint())) == "69019d9432cfbea8"
    assert h(pre27(RefineConfig(**{**rc.__dict__, "bf16": True}).fingerprint())) != "69019d9432cfbea8"
    for preset in ("smoke", "laptop", "workstation", "paper"):
        p = load_preset(preset)
        old = json.loads(json.dumps(p))  # the params as they were before the key existed
        for g in ("stage2", "stage3"):
            assert p[g]["bf16"] is False
            old[g].pop("bf16")
        assert fingerprint(old, ["stage2", "stage3"]) == fingerprint(p, ["stage2", "stage3"])
        a, b = config_from_params(p), config_from_params(old)
        assert not a.bf16 and run_key(a, "d", lap, "random", 1000, "c") == \
            run_key(b, "d", lap, "random", 1000, "c")
        kw = dict(algo="ppo_laptop", policy="crowdnav_laptop", horizon_steps=None)
        assert config_from_group(p, "stage3", **kw).fingerprint() == \
            config_from_group(old, "stage3", **kw).fingerprint()
        assert training_config(p, "card", "random").fingerprint() == \
            training_config(old, "card", "random").fingerprint()
        for g in ("stage2", "stage3"):  # on: every key and fingerprint of that group moves
            q = json.loads(json.dumps(p))
            q[g]["bf16"] = True
            assert fingerprint(q, [g]) != fingerprint(p, [g])
            assert config_from_group(q, g, **kw).fingerprint() != \
                config_from_group(p, g, **kw).fingerprint()
        assert config_from_params(q).bf16 is True
        assert run_key(config_from_params(q), "d", lap, "random", 1000, "c") != \
            run_key(a, "d", lap, "random", 1000, "c")
        assert training_config(q, "eureka", "random").train_bf16 is True
        assert training_config(q, "card", "random").fingerprint() != \
            training_config(p, "card", "random").fingerprint()
    bad = load_preset("smoke")
    bad["stage3"]["bf16"] = "yes"
    for call in (lambda: config_from_params(bad), lambda: training_config(bad, "card", "random"),
                 lambda: config_from_group(bad, "stage3", **kw)):
        with pytest.raises(ValueError, match="bf16"):
            call()
