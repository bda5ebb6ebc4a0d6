"""Score1 against scipy.stats.spearmanr and the sanity cases of the issue."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import spearmanr

from evonav.search.score1 import (RulesConfig, Score1, ScenarioFrames, cumulative_frames,
                                  frames_from_episodes, rules_scores, scenario_score)


def _scenario(rng: np.random.Generator, n: int = 8):
    """Straight-line trajectories towards a goal at (8, 0) with random speeds and outcomes."""
    goal = np.array([8.0, 0.0])
    pos, outcomes = [], []
    for i in range(n):
        speed = rng.uniform(0.05, 0.25)
        T = int(rng.integers(20, 60))
        xs = np.minimum(np.arange(T + 1) * speed, 8.0)
        p = np.stack([xs, rng.normal(0, 0.05, T + 1)], axis=1)
        p[0] = 0.0
        end_d = np.linalg.norm(p[-1] - goal)
        outcomes.append("success" if end_d < 0.3 else ("collision" if i % 3 == 0 else "timeout"))
        pos.append(p)
    return pos, goal, outcomes


def _key_rewards(frames: ScenarioFrames) -> list[np.ndarray]:
    """Per-step rewards whose cumulative sum is a strictly monotone function of the default
    rules key (succeeded, not_collided, progress): three tiers, progress within a tier."""
    key = 1e4 * frames.succeeded - 1e3 * frames.collided + frames.progress
    n, F = key.shape
    out = []
    for i in range(n):
        k = key[i]
        out.append(np.diff(np.r_[0.0, k]))
    return out


def test_columnwise_spearman_matches_scipy():
    rng = np.random.default_rng(0)
    pos, goal, outc = _scenario(rng)
    fr = frames_from_episodes(pos, goal, outc, dt=0.25)
    rewards = [rng.normal(size=len(p) - 1) for p in pos]
    rr = rules_scores(fr)
    cum = cumulative_frames(rewards, fr.progress.shape[1])
    vals = []
    for f in range(cum.shape[1]):
        if np.ptp(rr[:, f]) == 0:
            continue
        vals.append(0.0 if np.ptp(cum[:, f]) == 0 else spearmanr(rr[:, f], cum[:, f]).statistic)
    assert scenario_score(fr, rewards) == pytest.approx(np.mean(vals), abs=1e-12)


def test_rules_key_reward_scores_one_negation_minus_one_random_zero():
    rng = np.random.default_rng(1)
    scen, rew_key, rew_neg, rew_rand = [], [], [], []
    for _ in range(20):
        pos, goal, outc = _scenario(rng)
        fr = frames_from_episodes(pos, goal, outc, dt=0.25)
        scen.append(fr)
        kr = _key_rewards(fr)
        rew_key.append(kr)
        rew_neg.append([-r for r in kr])
        rew_rand.append([rng.normal(size=len(p) - 1) for p in pos])
    s = Score1(scen)
    assert s(rew_key)[0] == pytest.approx(1.0, abs=1e-9)
    assert s(rew_neg)[0] == pytest.approx(-1.0, abs=1e-9)
    assert abs(s(rew_rand)[0]) < 0.15


def test_frozen_after_end_and_outcomes():
    pos = [np.array([[0, 0], [1, 0], [2, 0]], float), np.array([[0, 0], [0.5, 0], [1, 0], [1.5, 0], [2, 0]], float)]
    fr = frames_from_episodes(pos, np.array([2.0, 0.0]), ["collision", "success"], dt=0.5)
    assert fr.progress.shape == (2, 4)
    np.testing.assert_allclose(fr.progress[0], [1, 2, 2, 2])
    assert fr.collided[0].tolist() == [False, True, True, True]
    assert fr.succeeded[1].tolist() == [False, False, False, True]
    np.testing.assert_allclose(cumulative_frames([np.array([1.0, 2.0]), np.ones(4)], 4),
                               [[1, 3, 3, 3], [1, 2, 3, 4]])


def test_key_order_and_binning_change_the_ranking():
    # trajectory 0: more progress but collided; trajectory 1: a bit less progress, safe
    fr = ScenarioFrames(succeeded=np.zeros((2, 1), bool), collided=np.array([[True], [False]]),
                        progress=np.array([[3.2], [3.0]]), time=np.ones((2, 1)))
    assert rules_scores(fr)[:, 0].tolist() == [1.0, 2.0], "default: collided tier below"
    progress_first = RulesConfig(key=("succeeded", "progress", "not_collided"))
    assert rules_scores(fr, progress_first)[:, 0].tolist() == [2.0, 1.0]
    binned = RulesConfig(key=("succeeded", "progress", "not_collided"), progress_bin=1.0)
    assert rules_scores(fr, binned)[:, 0].tolist() == [1.0, 2.0]


def test_constant_frames_treatment():
    fr = ScenarioFrames(succeeded=np.zeros((3, 2), bool), collided=np.zeros((3, 2), bool),
                        progress=np.array([[0.0, 1.0], [0.0, 2.0], [0.0, 3.0]]), time=np.ones((3, 2)))
    const = [np.zeros(2)] * 3
    # frame 1: rules constant -> skipped; frame 2: reward constant -> constant_reward_score
    assert scenario_score(fr, const) == 0.0
    assert scenario_score(fr, const, RulesConfig(constant_reward_score=-0.5)) == -0.5
    with pytest.raises(ValueError, match="unknown components"):
        RulesConfig(key=("speed",))
