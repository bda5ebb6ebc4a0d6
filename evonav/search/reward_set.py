"""The fixed, diverse reward sets of the benchmarks: Stage I's rules key (``benchmarks/rules_key.py``),
the anchors of ``benchmarks/search_quality.py`` and the fidelity sweep
(``benchmarks/fidelity_sweep.py``).

Every entry is ``name -> source`` of a ``compute_reward(inst, traj)`` (our own code, written for
this benchmark, or drawn from the offline proposer with fixed seeds):

* :func:`reward_set` (16, unchanged since the first rules-key measurement): the seed, CrowdNav++'s
  reward, progress-only, collision-blind, sparse terminal-only, hand-written variants of the seed
  with and without safety terms (distance-dependent, predicted-intrusion, time cost), and random
  genomes of both offline libraries (two ``expert``, three ``neutral``);
* :func:`extended_set` (32, issue 27): those 16 plus, per offline library, five variants of the
  seed (the band of Score1 where Stage I's finalists live) and three more random genomes;
* :data:`FIDELITY_SET` (16 of the 32): the rewards the fidelity sweep trains at every fidelity,
  spread over Score1 from the seed's band down to random genomes that never reach the goal;
* :func:`split_halves`: the fixed split of the 32 into a selection and a held-out half (a seeded
  hash of each name, stratified by origin and fidelity-set membership), made without any score.
"""

from __future__ import annotations

import hashlib

from evonav.llm.base import OpContext
from evonav.llm.offline import OfflineProposer
from evonav.rewards.builtin import CROWDNAV_REWARD_SOURCE, SEED_REWARD_SOURCE

_HEAD = '''import math

import numpy as np


def compute_reward(inst, traj):
    goal = inst["robot_goal"]
    here, before = traj[-1], traj[-2]
    d_now = float(np.hypot(here[0] - goal[0], here[1] - goal[1]))
    d_before = float(np.hypot(before[0] - goal[0], before[1] - goal[1]))
    humans = inst["human_positions"]
    if humans.shape[0] > 0:
        gaps = (np.hypot(humans[:, 0] - here[0], humans[:, 1] - here[1])
                - inst["robot_radius"] - inst["human_radii"])
        d_min = float(gaps.min())
    else:
        d_min = 1e3
    reached = d_now < inst["goal_threshold"]
    collided = d_min < 0.0
'''

PROGRESS_ONLY = _HEAD + '''    return 2.0 * (d_before - d_now)
'''

COLLISION_BLIND = _HEAD + '''    if reached:
        return 10.0
    return 2.0 * (d_before - d_now)
'''

SPARSE = _HEAD + '''    if reached:
        return 10.0
    if collided:
        return -20.0
    return 0.0
'''

#: the seed plus a distance-dependent safety penalty (grows as the closest person nears)
SEED_SAFETY = _HEAD + '''    if reached:
        return 10.0
    if collided:
        return -20.0
    safety_scale = 0.3
    safety_weight = 0.4
    return 2.0 * (d_before - d_now) - safety_weight * math.exp(-d_min / safety_scale)
'''

#: the seed plus a penalty for standing in a person's predicted positions
SEED_INTRUSION = _HEAD + '''    if reached:
        return 10.0
    if collided:
        return -20.0
    reward = 2.0 * (d_before - d_now)
    pred = inst["human_predictions"][inst["human_visible"]]
    if pred.shape[0] > 0:
        dist = np.hypot(pred[:, :, 0] - here[0], pred[:, :, 1] - here[1])
        if bool((dist < 0.6).any()):
            reward -= 1.0
    return reward
'''

SEED_TIME = _HEAD + '''    if reached:
        return 10.0
    if collided:
        return -20.0
    return 2.0 * (d_before - d_now) - 0.05
'''

#: hand-written: terminal + progress + safety hinge + intrusion + time cost
FULL_SAFE = _HEAD + '''    if reached:
        return 15.0
    if collided:
        return -25.0
    margin = 0.5
    reward = 3.0 * (d_before - d_now) - 0.02
    if d_min < margin:
        reward -= 1.5 * (margin - d_min)
    pred = inst["human_predictions"][inst["human_visible"]]
    if pred.shape[0] > 0:
        dist = np.hypot(pred[:, :, 0] - here[0], pred[:, :, 1] - here[1])
        if bool((dist < 0.6).any()):
            reward -= 0.5
    return reward
'''

#: hand-written without safety shaping: terminal + stronger progress + time cost
FULL_UNSAFE = _HEAD + '''    if reached:
        return 15.0
    if collided:
        return -25.0
    return 3.0 * (d_before - d_now) - 0.02
'''

#: rewards getting close to people (a deliberately bad shaping)
SEEK_HUMANS = _HEAD + '''    if reached:
        return 10.0
    if collided:
        return -20.0
    return 2.0 * (d_before - d_now) + 0.3 * math.exp(-d_min / 0.5)
'''


def reward_set() -> dict[str, str]:
    """The fixed reward set: ``{name: source}`` (16 rewards)."""
    out = {"seed": SEED_REWARD_SOURCE, "crowdnav": CROWDNAV_REWARD_SOURCE,
           "progress_only": PROGRESS_ONLY, "collision_blind": COLLISION_BLIND, "sparse": SPARSE,
           "seed+safety_exp": SEED_SAFETY, "seed+intrusion": SEED_INTRUSION,
           "seed+time": SEED_TIME, "full_safe": FULL_SAFE, "full_unsafe": FULL_UNSAFE,
           "seek_humans": SEEK_HUMANS}
    for lib in ("expert", "neutral"):
        prop = OfflineProposer(seed=0, library=lib)
        for k in range(1, 4) if lib == "neutral" else range(1, 3):
            p = prop.random_restart(context=OpContext(stage="reward_set", seed=1000 + k))
            out[f"random_{lib}_{k}"] = p.source
    return out


#: The hand-written rewards (every other reward of the sets is drawn from the offline proposer).
HANDWRITTEN = ("seed", "crowdnav", "progress_only", "collision_blind", "sparse", "seed+safety_exp",
               "seed+intrusion", "seed+time", "full_safe", "full_unsafe", "seek_humans")

#: Context seeds of the generated rewards of :func:`extended_set` (disjoint from the 1000s above).
VARIANT_SEED = 2000
RESTART_SEED = 2100


def extended_set() -> dict[str, str]:
    """The 32-reward set of issue 27: :func:`reward_set` plus, per offline library
    (``expert``, ``neutral``), variants 0-4 of the seed (``<lib>_v<k>``: variant 0 perturbs the
    seed's constants, the others add one to three library terms) and three random genomes
    (``<lib>_r<k>``), all drawn with fixed seeds."""
    from evonav.rewards.builtin import SEED_REWARD_SOURCE as seed

    out = reward_set()
    for lib in ("expert", "neutral"):
        prop = OfflineProposer(seed=0, library=lib)
        variants = prop.initial_population(seed, 5,
                                           context=OpContext(stage="reward_set", seed=VARIANT_SEED))
        for k, p in enumerate(variants):
            out[f"{lib}_v{k}"] = p.source
        for k in range(1, 4):
            p = prop.random_restart(context=OpContext(stage="reward_set", seed=RESTART_SEED + k))
            out[f"{lib}_r{k}"] = p.source
    return out


#: The fidelity set (16 of :func:`extended_set`): all 11 hand-written rewards (the seed and its
#: safety / intrusion / time variants at the top of Score1, CrowdNav++, progress-only and
#: collision-blind rewards, a sparse one, one that seeks people), two generated variants of the
#: seed with safety terms (``expert_v4``: predicted intrusion + exponential safety + distance to
#: goal; ``neutral_v1``: a linear safety margin + smoothness) and three random genomes whose
#: Score1 (docs/rules_key/score1.csv, key K6) is 0.75, 0.14 and -0.13: not only near-tied
#: finalists.
FIDELITY_SET = HANDWRITTEN + ("expert_v4", "neutral_v1", "random_expert_1", "random_expert_2",
                              "random_neutral_2")

#: Salt of the split's hash: changing it draws another split (do not, once outcomes are known).
SPLIT_SALT = "evonav-issue27-rules-key-split"


def origin(name: str) -> str:
    """``"hand"`` for a hand-written reward, else ``"generated"``."""
    return "hand" if name in HANDWRITTEN else "generated"


def split_halves(names=None, salt: str = SPLIT_SALT) -> dict[str, tuple[str, ...]]:
    """The fixed split into ``{"selection": names, "heldout": names}`` (default: the names of
    :func:`extended_set`), decided by names alone, never by a score or an outcome.

    Strata: (origin, in :data:`FIDELITY_SET`); within a stratum the names are ordered by
    SHA-256 of ``salt:name`` and dealt alternately, the alternation running on across strata, so
    the halves differ in size by at most one and each holds about half of every stratum."""
    names = list(extended_set()) if names is None else list(names)
    if len(set(names)) != len(names):
        raise ValueError("split_halves: duplicate names")
    halves: dict[str, list[str]] = {"selection": [], "heldout": []}
    turn = 0
    strata = sorted({(origin(n), n in FIDELITY_SET) for n in names})
    for stratum in strata:
        group = [n for n in names if (origin(n), n in FIDELITY_SET) == stratum]
        group.sort(key=lambda n: hashlib.sha256(f"{salt}:{n}".encode()).hexdigest())
        for n in group:
            halves["selection" if turn % 2 == 0 else "heldout"].append(n)
            turn += 1
    return {k: tuple(v) for k, v in halves.items()}


def fidelity_set() -> dict[str, str]:
    """``{name: source}`` of :data:`FIDELITY_SET`, in that order."""
    ext = extended_set()
    return {n: ext[n] for n in FIDELITY_SET}


#: The fixed sets by name (``proxy_consistency.select``): name -> its size.
FIXED_SETS = {"fidelity_set": len(FIDELITY_SET), "extended_set": 32}


def named_set(which: str) -> dict[str, str]:
    """``{name: source}`` of the fixed set called ``which`` (one of :data:`FIXED_SETS`)."""
    if which not in FIXED_SETS:
        raise ValueError(f"fixed set must be one of {tuple(FIXED_SETS)}, got {which!r}")
    return fidelity_set() if which == "fidelity_set" else extended_set()


def set_digest(rewards: dict[str, str]) -> str:
    """A short SHA-256 over the set's names and sources (recorded beside results, so that a
    changed set, e.g. after an edit of the offline proposer, is visible)."""
    h = hashlib.sha256()
    for n in sorted(rewards):
        h.update(n.encode() + b"\0" + rewards[n].encode() + b"\0")
    return h.hexdigest()[:16]
