"""Score1 against scipy.stats.spearmanr and the sanity cases of the issue."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import spearmanr

from evonav.search.score1 import (OUTCOME_KEY, RulesConfig, Score1, ScenarioFrames,
                                  cumulative_frames, frames_from_episodes, rules_scores,
                                  scenario_score)

#: The outcome key (the tests' reference; the params' default is chosen in docs/score1.md).
K1 = RulesConfig(key=OUTCOME_KEY, bins=())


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
    """Per-step rewards whose cumulative sum is a strictly monotone function of the rules key
    K1 (succeeded, not_collided, progress): three tiers, progress within a tier."""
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
    rr = rules_scores(fr, K1)
    cum = cumulative_frames(rewards, fr.progress.shape[1])
    vals = []
    for f in range(cum.shape[1]):
        if np.ptp(rr[:, f]) == 0:
            continue
        vals.append(0.0 if np.ptp(cum[:, f]) == 0 else spearmanr(rr[:, f], cum[:, f]).statistic)
    assert scenario_score(fr, rewards, K1) == pytest.approx(np.mean(vals), abs=1e-12)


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
    s = Score1(scen, K1)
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
    assert rules_scores(fr, K1)[:, 0].tolist() == [1.0, 2.0], "outcome key: collided tier below"
    progress_first = RulesConfig(key=("succeeded", "progress", "not_collided"), bins=())
    assert rules_scores(fr, progress_first)[:, 0].tolist() == [2.0, 1.0]
    binned = RulesConfig(key=("succeeded", "progress", "not_collided"), bins=(), progress_bin=1.0)
    assert rules_scores(fr, binned)[:, 0].tolist() == [1.0, 2.0]


def test_constant_frames_treatment():
    fr = ScenarioFrames(succeeded=np.zeros((3, 2), bool), collided=np.zeros((3, 2), bool),
                        progress=np.array([[0.0, 1.0], [0.0, 2.0], [0.0, 3.0]]), time=np.ones((3, 2)))
    const = [np.zeros(2)] * 3
    # frame 1: rules constant -> skipped; frame 2: reward constant -> constant_reward_score
    assert scenario_score(fr, const, K1) == 0.0
    assert scenario_score(fr, const, replace(K1, constant_reward_score=-0.5)) == -0.5
    with pytest.raises(ValueError, match="unknown components"):
        RulesConfig(key=("speed",))


def _two_robot_record(gap_path, pred_hit, dt=0.25):
    """A minimal EpisodeRecord-like object: one human at the origin, the robot passing at the
    given centre distances; ``pred_hit[t]`` puts the human's prediction onto the robot."""
    from types import SimpleNamespace

    T = len(gap_path)
    rp = np.zeros((T + 1, 2))
    rp[1:, 0] = gap_path
    hp = np.zeros((T + 1, 1, 2))
    pred = np.full((T + 1, 1, 2, 2), 50.0)
    for t, hit in enumerate(pred_hit, start=1):
        if hit:
            pred[t, 0, 0] = rp[t]
    return SimpleNamespace(robot_pos=rp, human_pos=hp, human_radius=np.full((T + 1, 1), 0.3),
                           robot_radius=0.3, pred=pred, visible=np.ones((T + 1, 1), bool))


def test_safety_components_order_within_a_tier():
    """Two running trajectories with equal progress: the one that kept clear of the predicted
    positions (and a larger gap) must rank higher under a key with binned progress."""
    goal = np.array([10.0, 0.0])
    p = np.stack([np.linspace(0, 2, 9), np.zeros(9)], axis=1)
    recs = [_two_robot_record(np.full(8, 2.0), [0] * 8),
            _two_robot_record(np.full(8, 0.8), [0, 1, 1, 1, 0, 0, 0, 0])]
    p2 = p.copy()
    p2[1:, 0] += 1e-3  # a hair more progress, riskier
    fr = frames_from_episodes([p, p2], goal, ["timeout", "timeout"], 0.25,
                              records=recs)
    assert fr.intrusion[1, -1] == pytest.approx(0.75) and fr.intrusion[0, -1] == 0.0
    assert fr.min_gap[1, -1] == pytest.approx(0.2) and fr.min_gap[0, -1] == pytest.approx(1.4)
    key = RulesConfig(key=("succeeded", "not_collided", "progress", "neg_intrusion", "min_gap"),
                      bins=(("progress", 0.5),))
    r = rules_scores(fr, key)
    assert r[0, -1] > r[1, -1], "the safer trajectory ranks higher"
    # the old key lets (meaningless) progress differences decide
    r_old = rules_scores(fr, K1)
    assert r_old[1, -1] > r_old[0, -1]
    with pytest.raises(ValueError):
        RulesConfig(bins=(("speed", 1.0),))
    assert RulesConfig.from_dict({"bins": {"progress": 0.5}, "gap_cap": 0.5}).bin_of("progress") == 0.5


def test_default_rules_are_the_measured_key_and_a_custom_key_brings_no_bins():
    from evonav.params import load_preset
    from evonav.search.score1 import DEFAULT_BINS, DEFAULT_KEY

    d = RulesConfig()
    assert d.key == DEFAULT_KEY and d.bins == DEFAULT_BINS
    assert d.describe() == "succeeded > not_collided > progress"  # K1 of docs/score1.md
    for preset in ("smoke", "laptop", "workstation", "paper"):
        assert RulesConfig.from_dict(load_preset(preset)["stage1"]["rules"]) == d, preset
    assert RulesConfig.from_dict({"key": list(K1.key)}) == K1


def test_explain_names_every_criterion():
    from evonav.search.score1 import explain

    txt = explain(RulesConfig(key=("succeeded", "not_collided", "neg_intrusion", "progress"),
                              bins=(("neg_intrusion", 0.5),)))
    assert "(1) reached the goal" in txt and "(3) less time spent inside people's predicted" in txt
    assert "steps of 0.5 (s)" in txt and "Spearman" in txt
