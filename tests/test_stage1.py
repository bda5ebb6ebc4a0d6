"""Stage I end to end on a small real dataset: dataset round trip, Score1 sanity through the
sandbox, evolution with the offline proposer, and kill-and-resume equality."""

from __future__ import annotations

import json

import numpy as np
import pytest

from evonav.data.collect import collect_dataset
from evonav.data.dataset import TrajectoryDataset
from evonav.llm.factory import make_proposer
from evonav.rewards.builtin import CROWDNAV_REWARD_SOURCE, SEED_REWARD_SOURCE, inst_traj_from_record
from evonav.rewards.sandbox import SandboxPool
from evonav.search.evaluate1 import DatasetEvaluator
from evonav.search.population import Individual
from evonav.search.score1 import OUTCOME_KEY, RulesConfig
from evonav.search.stage1 import Stage1Config, Stage1Search

#: cumulative reward = 1e4 * succeeded - 1e3 * collided + progress: the outcome key (K1) itself
KEY_REWARD = """
import numpy as np
def compute_reward(inst, traj):
    goal = inst["robot_goal"]
    d_now = float(np.linalg.norm(traj[-1] - goal))
    d_prev = float(np.linalg.norm(traj[-2] - goal))
    gap = np.linalg.norm(inst["human_positions"] - traj[-1], axis=1) - inst["robot_radius"] - inst["human_radii"]
    collided = bool(np.any(gap < 0))
    success = (not collided) and d_now < inst["goal_threshold"]
    return 1e4 * float(success) + (d_prev - d_now) - 1e3 * float(collided)
"""
OUTCOME_RULES = RulesConfig(key=OUTCOME_KEY, bins=())
NEG_KEY_REWARD = KEY_REWARD.replace("return 1e4", "return -1.0 * (1e4").rstrip() + ")\n"
#: progress shaping only, blind to collisions: the default rules must rank it below the seed
PROGRESS_ONLY = """
import numpy as np
def compute_reward(inst, traj):
    goal = inst["robot_goal"]
    return float(np.linalg.norm(traj[-2] - goal) - np.linalg.norm(traj[-1] - goal))
"""
RANDOM_REWARD = """
import math
def compute_reward(inst, traj):
    x = math.sin(inst["time"] * 12.9898 + traj[-1][0] * 78.233 + traj[-1][1] * 37.719) * 43758.5453
    return x - math.floor(x) - 0.5
"""


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    ds = collect_dataset("random", 8, 10)
    folder = tmp_path_factory.mktemp("ds")
    ds.save(folder)
    return ds, folder


@pytest.fixture(scope="module")
def pool():
    with SandboxPool(2) as p:
        yield p


def _ind(name, src):
    return Individual(id=name, generation=0, source=src, func_name="compute_reward", operation="initial")


def test_dataset_spans_behaviours_and_outcomes(dataset):
    ds, _ = dataset
    assert len(ds) == 8 and len(ds.episodes()) == 80
    counts = ds.outcome_counts()
    assert all(counts[o] > 0 for o in ("success", "collision", "timeout")), counts
    assert len(ds.behaviour_counts()) == 10
    lengths = [e.num_steps for e in ds.episodes()]
    assert min(lengths) < 40 and max(lengths) > 150


def test_dataset_round_trip_gives_the_interface_objects(dataset):
    ds, folder = dataset
    back = TrajectoryDataset.load(folder, "random")
    for a, b in zip(ds.episodes(), back.episodes()):
        assert (a.num_steps, a.outcome, a.seed) == (b.num_steps, b.outcome, b.seed)
        for f in ("robot_pos", "human_pos", "human_vel", "human_radius", "pred"):
            np.testing.assert_allclose(getattr(a, f), getattr(b, f), atol=1e-5)
        assert np.array_equal(a.visible, b.visible)
    inst, traj = inst_traj_from_record(back.episodes()[0], 5)
    assert traj.shape == (6, 2) and inst["human_trajectories"].shape[0] == 6
    assert not traj.flags.writeable


def test_score1_sanity_through_the_sandbox(dataset, pool):
    ds, _ = dataset
    inds = [_ind(n, s) for n, s in [("key", KEY_REWARD), ("neg", NEG_KEY_REWARD), ("rand", RANDOM_REWARD),
                                      ("seed", SEED_REWARD_SOURCE), ("crowdnav", CROWDNAV_REWARD_SOURCE),
                                      ("progress", PROGRESS_ONLY)]]
    DatasetEvaluator(ds, pool, OUTCOME_RULES)(inds)
    s = {i.id: i.score for i in inds}
    assert all(i.failure is None for i in inds), [i.failure for i in inds]
    assert s["key"] > 0.97 and s["neg"] < -0.97
    assert abs(s["rand"]) < 0.2
    assert s["seed"] > s["rand"] + 0.3 and s["crowdnav"] > s["rand"] + 0.2
    assert s["progress"] < s["seed"] - 0.1, "a collision-blind reward must not match the rules"
    assert all(i.calls == ds.num_frames() for i in inds)


def test_failed_candidate_scores_worst_with_its_reason(dataset, pool):
    ds, _ = dataset
    bad = _ind("bad", "def compute_reward(inst, traj):\n    return inst['no_such_key']\n")
    DatasetEvaluator(ds, pool)([bad])
    assert bad.failure["kind"] == "exception" and "no_such_key" in bad.failure["message"]
    assert bad.fitness() == -np.inf


class _Killer:
    """Wraps an evaluator and simulates a kill (KeyboardInterrupt) at its n-th call."""

    def __init__(self, inner, n):
        self.inner, self.n, self.calls = inner, n, 0

    def __call__(self, inds):
        self.calls += 1
        if self.calls == self.n:
            raise KeyboardInterrupt("killed")
        self.inner(inds)


def _search(outdir, ds, pool, wrap=None):
    params = {"seed": 0, "llm": {"proposer": "offline", "mode": "auto"}}
    ev = DatasetEvaluator(ds, pool)
    cfg = Stage1Config(population=4, generations=3, seed=0)
    s = Stage1Search(cfg, make_proposer(params, outdir), wrap(ev) if wrap else ev, SEED_REWARD_SOURCE, outdir)
    return s, s.run()


def test_evolution_beats_the_seed_and_resumes_exactly(dataset, pool, tmp_path):
    ds, _ = dataset
    s, ref = _search(tmp_path / "ref", ds, pool)
    seed = _ind("seed", SEED_REWARD_SOURCE)
    DatasetEvaluator(ds, pool)([seed])
    assert ref[0].score > seed.score, "the offline evolution must improve on the seed"
    with pytest.raises(KeyboardInterrupt):
        _search(tmp_path / "k", ds, pool, wrap=lambda ev: _Killer(ev, 3))
    _, resumed = _search(tmp_path / "k", ds, pool)
    assert [(i.id, i.digest, i.score) for i in resumed] == [(i.id, i.digest, i.score) for i in ref]
    assert (tmp_path / "k" / "llm").exists()
    m = s.write_outputs(ref)
    assert m["best_score1"] == ref[0].score
    assert json.loads((tmp_path / "ref" / "convergence.json").read_text())[0]["generation"] == 0
