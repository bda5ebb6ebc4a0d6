"""The host loads a worker's model.zip without unpickling anything from it (evonav.rl.safe_load)."""

from __future__ import annotations

import base64
import io
import json
import pathlib
import zipfile

import cloudpickle
import numpy as np
import pytest
import torch as th

from evonav.rl.policies import get_policy_config, wrap_env_for_policy
from evonav.rl.safe_load import UnsafeModelError
from evonav.rl.train import build_model, get_algo_config, load_model
from tests.rl_fakes import FakeCrowdVecEnv

TINY = {"a2c": {"preset": "a2c_proxy", "num_envs": 2},
        "ppo": {"preset": "ppo_laptop", "num_envs": 2, "n_steps": 8, "n_minibatches": 2, "n_epochs": 1}}
POLICIES = {"proxy_a2c": "a2c", "crowdnav_laptop": "ppo", "crowdnav_laptop_w64": "ppo",
            "crowdnav_laptop_gru": "ppo"}


class Evil:
    """Unpickling this touches ``marker`` (stands in for arbitrary code)."""

    def __init__(self, marker: pathlib.Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (pathlib.Path.touch, (self.marker,))


def _sb3_class(name: str):
    from sb3_contrib import RecurrentPPO
    from stable_baselines3 import A2C, PPO

    return {"proxy_a2c": A2C, "crowdnav_laptop": PPO, "crowdnav_laptop_w64": PPO,
            "crowdnav_laptop_gru": RecurrentPPO}[name]


@pytest.fixture(scope="module")
def saved(tmp_path_factory) -> dict[str, pathlib.Path]:
    th.set_num_threads(1)
    out = {}
    for name, algo in POLICIES.items():
        pol = get_policy_config(name)
        env = wrap_env_for_policy(FakeCrowdVecEnv(num_envs=2, horizon=6), pol)
        model = build_model(get_algo_config(TINY[algo]), pol, env, seed=0)
        model.learn(total_timesteps=16)
        out[name] = tmp_path_factory.mktemp(name) / "model.zip"
        model.save(out[name])
    return out


def _rewrite(src: pathlib.Path, dst: pathlib.Path, edit_data=None, files: dict | None = None) -> None:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for name in zin.namelist():
            blob = zin.read(name)
            if name == "data" and edit_data is not None:
                d = json.loads(blob)
                edit_data(d)
                blob = json.dumps(d).encode()
            if files and name in files:
                blob = files[name]
            zout.writestr(name, blob)
        for name, blob in (files or {}).items():
            if name not in zin.namelist():
                zout.writestr(name, blob)


def _blob(obj) -> str:
    return base64.b64encode(cloudpickle.dumps(obj)).decode()


@pytest.mark.parametrize("name", list(POLICIES))
def test_safe_load_matches_sb3_load(saved, name) -> None:
    pol = get_policy_config(name)
    ours = load_model(saved[name], pol)
    ref = _sb3_class(name).load(saved[name], device="cpu")
    assert type(ours) is type(ref)
    sd_o, sd_r = ours.policy.state_dict(), ref.policy.state_dict()
    assert sd_o.keys() == sd_r.keys() and all(th.equal(sd_o[k], sd_r[k]) for k in sd_o)
    assert ours.observation_space == ref.observation_space
    assert ours.action_space == ref.action_space
    obs = wrap_env_for_policy(FakeCrowdVecEnv(num_envs=5, seed=3), pol).reset()
    a, _ = ours.predict(obs, deterministic=True)
    b, _ = ref.predict(obs, deterministic=True)
    np.testing.assert_array_equal(a, b)
    with th.no_grad():  # same distribution, not just the same mean
        o_t, _ = ours.policy.obs_to_tensor(obs)
        if name.endswith("gru"):
            return
        d_o, d_r = ours.policy.get_distribution(o_t), ref.policy.get_distribution(o_t)
        assert th.allclose(d_o.distribution.stddev, d_r.distribution.stddev)


def test_payload_in_known_field_is_never_unpickled(saved, tmp_path) -> None:
    marker = tmp_path / "pwned"

    def poison(d):
        for key in ("observation_space", "policy_class", "lr_schedule", "_last_obs"):
            d[key][":serialized:"] = _blob(Evil(marker))

    bad = tmp_path / "bad.zip"
    _rewrite(saved["crowdnav_laptop"], bad, poison)
    model = load_model(bad, "crowdnav_laptop")
    assert not marker.exists()
    assert model.policy is not None
    # the crafted file is a real attack on SB3's own loader (so this test can fail)
    from stable_baselines3 import PPO

    with pytest.raises(Exception):
        PPO.load(bad, device="cpu")
    assert marker.exists()


def test_unknown_serialized_key_is_refused(saved, tmp_path) -> None:
    marker = tmp_path / "pwned"
    bad = tmp_path / "bad.zip"
    _rewrite(saved["proxy_a2c"], bad,
             lambda d: d.update(evil={":type:": "<class 'x'>", ":serialized:": _blob(Evil(marker))}))
    with pytest.raises(UnsafeModelError, match="unknown pickled entries.*evil"):
        load_model(bad, "proxy_a2c")
    assert not marker.exists()


@pytest.mark.parametrize("member", ["policy.pth", "policy.optimizer.pth", "pytorch_variables.pth"])
def test_pickle_in_tensor_files_is_refused(saved, tmp_path, member) -> None:
    marker = tmp_path / "pwned"
    buf = io.BytesIO()
    th.save({"x": Evil(marker)}, buf)
    bad = tmp_path / "bad.zip"
    _rewrite(saved["crowdnav_laptop"], bad, files={member: buf.getvalue()})
    with pytest.raises(UnsafeModelError, match="not plain tensors"):
        load_model(bad, "crowdnav_laptop")
    assert not marker.exists()


def test_extra_file_and_nonempty_variables_refused(saved, tmp_path) -> None:
    bad = tmp_path / "extra.zip"
    _rewrite(saved["proxy_a2c"], bad, files={"evil.pkl": b"x"})
    with pytest.raises(UnsafeModelError, match="unexpected files"):
        load_model(bad, "proxy_a2c")
    buf = io.BytesIO()
    th.save({"policy.action_net.weight": th.zeros(2, 2)}, buf)
    _rewrite(saved["proxy_a2c"], bad, files={"pytorch_variables.pth": buf.getvalue()})
    with pytest.raises(UnsafeModelError, match="unexpected pytorch variables"):
        load_model(bad, "proxy_a2c")


def test_wrong_policy_config_is_a_clear_error(saved) -> None:
    with pytest.raises(UnsafeModelError, match="policy_kwargs"):
        load_model(saved["crowdnav_laptop"], "crowdnav_paper_ff")


def test_unparseable_space_is_refused(saved, tmp_path) -> None:
    bad = tmp_path / "bad.zip"
    _rewrite(saved["proxy_a2c"], bad,
             lambda d: d["observation_space"].update(spaces="{'a': Discrete(3)}"))
    with pytest.raises(UnsafeModelError, match="uniform-bound Boxes"):
        load_model(bad, "proxy_a2c")


def test_plain_key_shadowing_a_method_is_refused(saved, tmp_path) -> None:
    bad = tmp_path / "bad.zip"
    _rewrite(saved["proxy_a2c"], bad, lambda d: d.update(predict="x"))
    with pytest.raises(UnsafeModelError, match="overwrite methods.*predict"):
        load_model(bad, "proxy_a2c")


def test_huge_rollout_is_refused(saved, tmp_path) -> None:
    bad = tmp_path / "bad.zip"
    _rewrite(saved["proxy_a2c"], bad, lambda d: d.update(n_steps=10**9))
    with pytest.raises(UnsafeModelError, match="implausible"):
        load_model(bad, "proxy_a2c")
