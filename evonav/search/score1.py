"""Stage I fitness: Spearman agreement between a rules ranking and a candidate's cumulative reward.

For scenario ``j`` with ``N_traj`` trajectories and frames ``f = 1..F_j`` (``F_j`` = the longest
trajectory's step count), two orderings of the trajectories are compared at every frame:

* the **rules ranking**: a lexicographic key over each trajectory's state *by frame f*, built
  from :data:`KEY_COMPONENTS` (outcome tiers, progress, and the safety / efficiency terms of the
  paper's measurement matrix: intrusion time into the humans' predicted positions, the smallest
  gap to a human so far, elapsed time); a component can be binned (``bins``) so that near-ties
  of a higher component let the lower ones decide. The default key (:data:`DEFAULT_KEY`,
  :data:`DEFAULT_BINS`): the outcome tiers, then progress, unbinned (K1 of ``docs/score1.md``).
  It was chosen out of sample (issue 27): of seven candidate keys, it has the highest Spearman
  with the trained Stage III outcome on the selection half of 32 fixed rewards, no key within its
  interval both keeps the seed off the ceiling and leaves a safety term unpenalised, and its
  Spearman on the held-out half is 0.72 [0.32, 0.92] (``benchmarks/rules_key.py oos``,
  ``benchmarks/results/rules_key_oos.md``);
* the **reward ranking**: the candidate's cumulative reward over steps ``1..f``.

A trajectory that ended before ``f`` (success, collision) is frozen at its final state: it keeps
its outcome, progress and cumulative reward. ``Score1 = mean_j mean_f spearman(rules, reward)``
(paper eq. 1). Ties get average ranks (scipy.stats.rankdata). Frames where the rules ranking is
constant carry no information and are skipped; frames where the rules distinguish trajectories but
the reward is constant score ``constant_reward_score`` (default 0: a reward that cannot tell
trajectories apart earns nothing). A scenario with no informative frame is skipped.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.stats import rankdata

from evonav.data.frames import ScenarioFrames, frames_from_episodes  # noqa: F401  (re-exported)

#: Components a rules key can be built from; each is "larger is better":
#: succeeded / not_collided (outcome reached by frame f), progress (m towards the goal),
#: neg_time (-s elapsed until the end or frame f), neg_intrusion (-s spent inside a human's
#: predicted positions, ``intrusion_dist`` centre distance), min_gap (smallest surface gap to a
#: human so far, m, capped at ``gap_cap``).
KEY_COMPONENTS = ("succeeded", "progress", "not_collided", "neg_time", "neg_intrusion", "min_gap")
#: The outcome tiers, then progress (K1 of docs/score1.md: the default before issue 25's in-sample
#: choice, and again since issue 27's out-of-sample one).
OUTCOME_KEY = ("succeeded", "not_collided", "progress")
DEFAULT_KEY = OUTCOME_KEY
#: Bin widths of the default key (sorted by component, as :meth:`RulesConfig.from_dict` stores
#: them): none.
DEFAULT_BINS: tuple[tuple[str, float], ...] = ()
#: K6 of docs/score1.md, the default chosen in sample (issue 25) until issue 27.
K6_KEY = ("succeeded", "not_collided", "progress", "neg_intrusion", "min_gap", "neg_time")
K6_BINS = (("min_gap", 0.1), ("neg_intrusion", 0.5), ("progress", 1.0))
#: The paper's literal reading, kept for comparison ("success over progress over collision").
LITERAL_KEY = ("succeeded", "progress", "not_collided")


@dataclass(frozen=True)
class RulesConfig:
    """How the rules ranking is built.

    key: ordered components (most important first), from :data:`KEY_COMPONENTS`.
    progress_bin: if > 0, progress (m) is floored to multiples of this before ranking, so lower
        priority components can break near-ties (0 = raw progress, the literal reading).
    bins: ``{component: width}``, the same flooring for any component (units of the component;
        ``progress_bin`` is ``bins["progress"]``). Defaults to :data:`DEFAULT_BINS`;
        :meth:`from_dict` with a ``key`` and no ``bins`` uses none.
    gap_cap: min_gap above this (m) counts as equally safe.
    constant_reward_score: value of a frame whose reward ranking is constant while the rules are not.
    """

    key: tuple[str, ...] = DEFAULT_KEY
    progress_bin: float = 0.0
    constant_reward_score: float = 0.0
    bins: tuple[tuple[str, float], ...] = DEFAULT_BINS
    gap_cap: float = 1.0

    def __post_init__(self) -> None:
        bad = [k for k in self.key if k not in KEY_COMPONENTS]
        if bad or not self.key:
            raise ValueError(f"rules key {self.key!r}: unknown components {bad}; use {KEY_COMPONENTS}")
        badb = [k for k, _ in self.bins if k not in KEY_COMPONENTS]
        if badb:
            raise ValueError(f"rules bins for unknown components {badb}; use {KEY_COMPONENTS}")

    def bin_of(self, comp: str) -> float:
        d = dict(self.bins)
        if comp == "progress" and self.progress_bin > 0:
            return float(self.progress_bin)
        return float(d.get(comp, 0.0))

    @classmethod
    def from_dict(cls, d: dict | None) -> "RulesConfig":
        d = dict(d or {})
        if "key" in d:
            d["key"] = tuple(d["key"])
            d.setdefault("bins", {})  # the default bins belong to the default key only
        if "bins" in d:
            d["bins"] = tuple(sorted((str(k), float(v)) for k, v in dict(d["bins"] or {}).items()))
        unknown = set(d) - {"key", "progress_bin", "constant_reward_score", "bins", "gap_cap"}
        if unknown:
            raise ValueError(f"unknown rules options {sorted(unknown)}")
        return cls(**d)

    def describe(self) -> str:
        parts = []
        for k in self.key:
            b = self.bin_of(k)
            parts.append(f"{k}[{b:g}]" if b > 0 else k)
        return " > ".join(parts)


_PLAIN = {
    "succeeded": "reached the goal",
    "not_collided": "has not collided with a person",
    "progress": "distance gained towards the goal (m)",
    "neg_time": "less time taken (s)",
    "neg_intrusion": "less time spent inside people's predicted positions (s)",
    "min_gap": "larger smallest distance kept to any person so far (m)",
}


def explain(cfg: RulesConfig = RulesConfig()) -> str:
    """Plain-language account of what Score1 rewards under ``cfg`` (for Stage I prompts)."""
    tiers = []
    for k in cfg.key:
        b = cfg.bin_of(k)
        txt = _PLAIN[k]
        if b > 0:
            txt += f", counted in steps of {b:g}" + (" (m)" if k in ("progress", "min_gap") else
                                                     " (s)")
        if k == "min_gap":
            txt += f", beyond {cfg.gap_cap:g} m all equal"
        tiers.append(txt)
    order = "; then ".join(f"({i + 1}) {t}" for i, t in enumerate(tiers))
    return (
        "Candidates in this stage are scored without training, by Score1: on a fixed dataset "
        "of recorded episodes (several robot behaviours per scenario, same crowd), at every "
        "time step the episodes of a scenario are ordered twice: by the reward you write, "
        "summed from the start up to that step, and by a rule order. Score1 is the Spearman "
        "rank correlation of the two orders, averaged over steps and scenarios (from -1 to 1, "
        "higher is better). The rule order compares episodes by: " + order + ". A later "
        "criterion only matters between episodes that tie on all earlier ones. So the reward "
        "summed so far should separate these cases in this order of importance; a reward that "
        "gives every episode the same value at a step earns 0 for that step.")


def rules_scores(frames: ScenarioFrames, cfg: RulesConfig = RulesConfig()) -> np.ndarray:
    """A scalar per (trajectory, frame) whose order equals the lexicographic rules key.

    Returns ranks (average for ties) of shape (N_traj, F); higher = better by the rules.
    """
    comps = []
    zeros = np.zeros_like(frames.progress)
    for k in cfg.key:
        if k == "succeeded":
            c = frames.succeeded.astype(float)
        elif k == "not_collided":
            c = (~frames.collided).astype(float)
        elif k == "progress":
            c = frames.progress
        elif k == "neg_time":
            c = -frames.time
        elif k == "neg_intrusion":
            c = -(frames.intrusion if frames.intrusion is not None else zeros)
        else:  # min_gap
            g = frames.min_gap if frames.min_gap is not None else zeros
            c = np.minimum(g, cfg.gap_cap)
        b = cfg.bin_of(k)
        comps.append(np.floor(c / b) if b > 0 else c)
    n, F = frames.progress.shape
    out = np.empty((n, F))
    for f in range(F):
        # lexsort: last key is primary
        cols = [c[:, f] for c in reversed(comps)]
        order = np.lexsort(cols)
        keys = np.stack([c[:, f] for c in comps], axis=1)[order]
        # dense group ids along the sorted order, then average ranks for equal keys
        new_group = np.r_[True, np.any(keys[1:] != keys[:-1], axis=1)]
        dense = np.cumsum(new_group)
        ranks = np.empty(n)
        ranks[order] = rankdata(dense, method="average")
        out[:, f] = ranks
    return out


def cumulative_frames(rewards: Sequence[np.ndarray], num_frames: int) -> np.ndarray:
    """Cumulative reward per (trajectory, frame 1..F), frozen after each trajectory's end.

    rewards: per trajectory the per-step rewards of steps 1..T_i (length T_i).
    """
    out = np.empty((len(rewards), num_frames))
    for i, r in enumerate(rewards):
        c = np.cumsum(np.asarray(r, float))
        idx = np.minimum(np.arange(num_frames), len(c) - 1)
        out[i] = c[idx]
    return out


def _columnwise_spearman(a_ranks: np.ndarray, b: np.ndarray, constant_score: float) -> np.ndarray:
    """Spearman per column of (n, F) arrays, NaN where the rules column (a) is constant."""
    b_ranks = rankdata(b, axis=0, method="average")
    a_c = a_ranks - a_ranks.mean(axis=0)
    b_c = b_ranks - b_ranks.mean(axis=0)
    sa = np.sqrt((a_c**2).sum(axis=0))
    sb = np.sqrt((b_c**2).sum(axis=0))
    with np.errstate(invalid="ignore", divide="ignore"):
        rho = (a_c * b_c).sum(axis=0) / (sa * sb)
    rho = np.where(sb <= 1e-12, constant_score, rho)
    rho = np.where(sa <= 1e-12, np.nan, rho)
    return np.clip(rho, -1.0, 1.0)


def scenario_score(frames: ScenarioFrames, rewards: Sequence[np.ndarray],
                   cfg: RulesConfig = RulesConfig(), rules_ranks: np.ndarray | None = None) -> float:
    """Mean over informative frames of the per-frame Spearman correlation (NaN if none).

    rules_ranks: precomputed :func:`rules_scores` (they do not depend on the candidate).
    """
    F = frames.progress.shape[1]
    if rules_ranks is None:
        rules_ranks = rules_scores(frames, cfg)
    rho = _columnwise_spearman(rules_ranks, cumulative_frames(rewards, F), cfg.constant_reward_score)
    return float(np.nanmean(rho)) if np.isfinite(rho).any() else float("nan")


class Score1:
    """Scores candidates on a fixed set of scenarios; the rules ranks are computed once.

    >>> s = Score1(scenarios, RulesConfig())
    >>> value, per_scenario = s(rewards)   # rewards[j][i]: per-step rewards of trajectory i of scenario j
    """

    def __init__(self, scenarios: Sequence[ScenarioFrames], cfg: RulesConfig = RulesConfig()):
        self.scenarios = list(scenarios)
        self.cfg = cfg
        self.rules_ranks = [rules_scores(s, cfg) for s in self.scenarios]

    def __call__(self, rewards: Sequence[Sequence[np.ndarray]]) -> tuple[float, np.ndarray]:
        if len(rewards) != len(self.scenarios):
            raise ValueError(f"{len(self.scenarios)} scenarios but rewards for {len(rewards)}")
        per = np.array([scenario_score(s, r, self.cfg, rr)
                        for s, r, rr in zip(self.scenarios, rewards, self.rules_ranks)])
        if not np.isfinite(per).any():
            raise ValueError("no scenario has an informative frame (all rules rankings constant)")
        return float(np.nanmean(per)), per


def score1(scenarios: Sequence[ScenarioFrames], rewards: Sequence[Sequence[np.ndarray]],
           cfg: RulesConfig = RulesConfig()) -> float:
    """Score1 over a dataset: mean over scenarios (with an informative frame) of scenario_score.

    rewards[j][i] are the per-step rewards of trajectory i of scenario j.
    """
    return Score1(scenarios, cfg)(rewards)[0]
