"""Per-episode selection scores of a refinement candidate, and the noise of comparing two.

The selection score of an episode is +1 for a success, -1 for a collision and 0 for a timeout
(counted at the full episode length: :func:`evonav.rl.horizon.outcome_view`), so a candidate's
mean score is its quality ``q = SR - CR`` (:func:`evonav.search.lineage.quality`). Every
candidate of a refinement stage is evaluated on the same episodes: the stage's seed manifest
(scenario seeds) for every training seed, at the training crowd size. An episode is therefore
named by ``(training seed, scenario seed)``, and two candidates can be compared *paired*, episode
by episode: ``d = score_child - score_parent`` on the episodes both have.

Noise of the paired mean difference ``dbar`` over ``n`` episode pairs and ``S`` training seeds
(:func:`paired_diff`):

* evaluation noise ``se_eval = sd(d) / sqrt(n)``: what the scenarios add (pairing removes what
  the two candidates share: a scenario that defeats both, a scenario that both solve);
* training noise ``se_train = sqrt(2 / S) * seed_sd``: parent and child are different trainings,
  and a training's q varies with its seed (``seed_sd``, the standard deviation of q across
  training seeds at the stage's fidelity: measured by ``proxy_consistency``, its ``q_std``
  column; params ``<stage>.keep_seed_sd``). One training seed cannot measure it, so it is given;
* with ``S >= 2``, the spread of the per-seed mean differences ``se_seeds = sd_s(dbar_s) /
  sqrt(S)`` measures both together.

``se = max(sqrt(se_eval^2 + se_train^2), se_seeds)``. Without per-episode outcomes (an injected
evaluation that returns metrics only) the comparison is unpaired: ``se_eval`` from the two
quality standard errors (``paired = False`` in the record).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import pandas as pd

#: Selection score of an episode outcome.
OUTCOME_SCORE = {"success": 1.0, "collision": -1.0, "timeout": 0.0}


@dataclass(frozen=True)
class EpisodeScores:
    """One candidate's per-episode selection scores at crowd size ``H``: ``scores[(training
    seed, scenario seed)]`` in {+1, 0, -1}."""

    H: int
    scores: Mapping[tuple[int, int], float]

    @property
    def n(self) -> int:
        return len(self.scores)

    @property
    def train_seeds(self) -> tuple[int, ...]:
        return tuple(sorted({k[0] for k in self.scores}))

    def q(self) -> float:
        """Mean score (= SR - CR); NaN without episodes."""
        return float(np.mean(list(self.scores.values()))) if self.scores else math.nan

    def to_dict(self) -> dict[str, Any]:
        keys = sorted(self.scores)
        return {"H": int(self.H), "train_seed": [int(k[0]) for k in keys],
                "seed": [int(k[1]) for k in keys], "score": [float(self.scores[k]) for k in keys]}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "EpisodeScores":
        return cls(H=int(d["H"]), scores={(int(a), int(b)): float(s) for a, b, s in
                                         zip(d["train_seed"], d["seed"], d["score"])})

    @classmethod
    def from_episodes(cls, episodes: pd.DataFrame, human_num: int) -> "EpisodeScores":
        """From an evaluation's episode table (columns ``H, seed, train_seed`` and the outcome;
        ``outcome_full`` where the table has it, i.e. the full-length outcome of a short-horizon
        evaluation)."""
        ep = episodes[episodes["H"] == int(human_num)]
        col = "outcome_full" if "outcome_full" in ep.columns else "outcome"
        ts = ep["train_seed"] if "train_seed" in ep.columns else pd.Series(0, index=ep.index)
        return cls(H=int(human_num), scores={
            (int(t), int(s)): OUTCOME_SCORE[str(o)]
            for t, s, o in zip(ts, ep["seed"], ep[col])})


def read_scores(episodes_csv: Path, human_num: int) -> EpisodeScores | None:
    """:meth:`EpisodeScores.from_episodes` of an ``episodes.csv`` (None when absent or empty)."""
    p = Path(episodes_csv)
    if not p.is_file():
        return None
    ep = pd.read_csv(p)
    if ep.empty or not {"H", "seed", "outcome"} <= set(ep.columns):
        return None
    sc = EpisodeScores.from_episodes(ep, human_num)
    return sc if sc.n else None


@dataclass(frozen=True)
class PairedDiff:
    """``diff`` = mean(child - parent) of the selection score and its standard error ``se``
    (parts: ``se_eval``, ``se_train``, ``se_seeds``; see the module docstring) over ``n_pairs``
    episode pairs of ``n_seeds`` training seeds; ``paired`` False: compared from the two
    candidates' own standard errors (no per-episode outcomes)."""

    diff: float
    se: float
    n_pairs: int
    n_seeds: int
    se_eval: float
    se_train: float
    se_seeds: float | None
    paired: bool

    def to_dict(self) -> dict[str, Any]:
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in asdict(self).items()}


def _sd(x: np.ndarray) -> float:
    return float(x.std(ddof=1)) if x.size > 1 else math.nan


def paired_diff(child: EpisodeScores, parent: EpisodeScores, *, seed_sd: float = 0.0
                ) -> PairedDiff:
    """The paired difference ``child - parent`` over the episodes both were evaluated on.

    Raises:
        ValueError: the two share fewer than 2 episodes (nothing to pair).
    """
    keys = sorted(set(child.scores) & set(parent.scores))
    if len(keys) < 2:
        raise ValueError(f"{len(keys)} shared episodes: the candidates were not evaluated on "
                         "the same scenarios and training seeds")
    d = np.array([child.scores[k] - parent.scores[k] for k in keys], float)
    seeds = sorted({k[0] for k in keys})
    se_eval = _sd(d) / math.sqrt(d.size)
    se_train = math.sqrt(2.0 / len(seeds)) * float(seed_sd)
    per_seed = np.array([d[[k[0] == s for k in keys]].mean() for s in seeds])
    se_seeds = _sd(per_seed) / math.sqrt(len(seeds)) if len(seeds) > 1 else None
    se = math.hypot(se_eval, se_train)
    if se_seeds is not None:
        se = max(se, se_seeds)
    return PairedDiff(float(d.mean()), se, int(d.size), len(seeds), se_eval, se_train,
                      se_seeds, True)


def unpaired_diff(q_child: float, se_child: float, q_parent: float, se_parent: float,
                  n: int, n_seeds: int, *, seed_sd: float = 0.0) -> PairedDiff:
    """The difference of two candidates' qualities from their own standard errors (no
    per-episode outcomes to pair), with the same training-noise term."""
    se_eval = math.hypot(se_child, se_parent)
    se_train = math.sqrt(2.0 / max(n_seeds, 1)) * float(seed_sd)
    return PairedDiff(float(q_child - q_parent), math.hypot(se_eval, se_train), int(n),
                      int(n_seeds), se_eval, se_train, None, False)


def score_interval(q: float, scores: EpisodeScores | None, se_fallback: float, n_seeds: int, *,
                   seed_sd: float = 0.0, z: float = 1.96) -> dict[str, Any]:
    """One candidate's selection score with its uncertainty: ``{q, q_se, q_lo, q_hi, n, n_seeds,
    se_kind}``. ``q_se`` combines the evaluation noise (``sd(score) / sqrt(n)``, or
    ``se_fallback`` without per-episode scores) with the training noise ``seed_sd / sqrt(S)``,
    or the spread of the per-seed q with ``S >= 2`` seeds when that is larger; the interval is
    ``q +- z q_se`` clipped to [-1, 1]."""
    if scores is not None and scores.n > 1:
        v = np.array(list(scores.scores.values()), float)
        se_eval, n, kind = _sd(v) / math.sqrt(v.size), int(v.size), "episodes"
        seeds = scores.train_seeds
        per = np.array([np.mean([s for k, s in scores.scores.items() if k[0] == t]) for t in seeds])
        se_seeds = _sd(per) / math.sqrt(len(seeds)) if len(seeds) > 1 else None
        n_seeds = len(seeds)
    else:
        se_eval, n, kind, se_seeds = float(se_fallback), None, "metrics", None
    se = math.hypot(se_eval, float(seed_sd) / math.sqrt(max(n_seeds, 1)))
    if se_seeds is not None:
        se = max(se, se_seeds)
    return {"q": float(q), "q_se": float(se), "q_lo": max(-1.0, float(q) - z * se),
            "q_hi": min(1.0, float(q) + z * se), "n": n, "n_seeds": int(n_seeds),
            "se_kind": kind}


__all__ = ["OUTCOME_SCORE", "EpisodeScores", "read_scores", "PairedDiff", "paired_diff",
           "unpaired_diff", "score_interval"]
