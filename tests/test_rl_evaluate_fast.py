"""The fast evaluation path gives the reference path's results: the same outcomes, steps and
counts in every episode, and every float metric within the kernels' rounding
(:mod:`tests.float_compare`; the two paths batch the network's rows differently, which on some
CPUs picks other BLAS kernels, so the last bits of a float may differ).

Reference = what ``evaluate_model`` did before: SB3 ``predict`` on every env slot, 16 slots.
Fast = the direct no-grad mean-action forward on the active slots only (rows padded to 16), one
torch thread, the default batch (all episodes at once) or an odd small one. Uses the committed
trained policy ``tests/fixtures/trained_laptop_H5.zip`` (laptop network, framestack history), so
the episodes are long and varied (successes, collisions, timeouts, respawns, goal changes).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from evonav.rl.evaluate import (DEFAULT_BATCH_SIZE, SB3RobotPolicy, evaluate_model, load_policy,
                                torch_threads_set)
from evonav.rl.train import resolve_sim_config
from evonav.sim.evaluate import eval_phase_config
from evonav.sim.manifest import make_manifest
from evonav.sim.world import World
from tests.float_compare import assert_episodes_match

FIXTURE = Path(__file__).parent / "fixtures" / "trained_laptop_H5.zip"
SIM = {"setting": "random", "human_num": 5, "max_human_num": 20}
#: 16 seeds: the reference path with its default 16 slots then really runs 16-row batches.
SEEDS = make_manifest("test", 16).seeds


def _policy(direct: bool) -> SB3RobotPolicy:
    return SB3RobotPolicy(load_policy(FIXTURE, "crowdnav_laptop").model, "crowdnav_laptop",
                          name="trained", direct=direct)


@pytest.fixture(scope="module")
def reference() -> pd.DataFrame:
    ref = _policy(direct=False)
    assert not ref.direct
    ep, _ = evaluate_model(ref, SEEDS, resolve_sim_config(SIM), human_nums=[5, 20], batch_size=16)
    return ep


@pytest.mark.parametrize("batch_size", [DEFAULT_BATCH_SIZE, 5])
def test_fast_path_matches_the_reference(reference, batch_size) -> None:
    fast = _policy(direct=True)
    assert fast.direct
    ep, summary = evaluate_model(fast, SEEDS, resolve_sim_config(SIM), human_nums=[5, 20],
                                 batch_size=batch_size)
    assert_episodes_match(ep, reference)
    # the episodes are not trivial: several outcomes and lengths
    assert reference["outcome"].nunique() >= 2 and reference["steps"].nunique() > 5
    assert sorted(summary["H"]) == [5, 20]


def test_mean_action_is_predict_and_row_independent() -> None:
    """``mean_action`` equals ``predict`` on a full batch, and a row's action does not depend on
    which or how many other rows are in the batch (below 16 rows the padding takes over)."""
    pol = _policy(direct=True)
    sim = eval_phase_config(resolve_sim_config({**SIM, "human_num": 20}))
    w = World(sim, 40)
    w.reset(np.arange(40), [int(s) for s in SEEDS] + list(range(24)))
    pol.reset(w, np.arange(40))
    obs = pol.observe(w.observe())
    full = pol.mean_action(obs)
    pred, _ = pol.model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(full, pred)
    rng = np.random.default_rng(0)
    for m in (1, 2, 7, 15, 16, 17, 33):
        idx = rng.choice(40, m, replace=False)
        got = pol.mean_action({k: v[idx] for k, v in obs.items()})
        np.testing.assert_array_equal(got, full[idx])


def test_recurrent_and_stochastic_policies_keep_predict() -> None:
    model = load_policy(FIXTURE, "crowdnav_laptop").model
    assert not SB3RobotPolicy(model, "crowdnav_laptop", deterministic=False).direct
    assert not SB3RobotPolicy(model, "crowdnav_laptop_gru").direct
    assert not SB3RobotPolicy(None, "crowdnav_laptop").direct


def test_torch_threads_are_restored() -> None:
    before = torch.get_num_threads()
    with torch_threads_set(1):
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == before
    with torch_threads_set(None):
        assert torch.get_num_threads() == before
    with pytest.raises(ValueError):
        with torch_threads_set(0):
            pass


def test_recurrent_predict_path_is_batch_invariant_from_16_slots() -> None:
    """DS-RNN (the protocol's recurrent row) stays on ``predict`` over every slot; with the new
    default batch its batches are larger, which must not change an outcome or a count, and moves a
    float metric by no more than the kernels' rounding (>= 16 rows)."""
    from evonav.rl.policies import get_policy_config, wrap_env_for_policy
    from evonav.rl.train import build_model, default_env_factory, get_algo_config

    sim = resolve_sim_config(SIM)
    pcfg, acfg = get_policy_config("dsrnn_laptop"), get_algo_config("ppo_laptop")
    env = wrap_env_for_policy(default_env_factory(sim, acfg.num_envs, "crowdnav_nopred", 0), pcfg)
    model = build_model(acfg, pcfg, env, seed=0)
    seeds = make_manifest("test", 20).seeds
    eps = [evaluate_model(SB3RobotPolicy(model, pcfg), seeds, sim, batch_size=bs,
                          horizon_steps=40)[0] for bs in (16, DEFAULT_BATCH_SIZE)]
    assert_episodes_match(eps[1], eps[0])
