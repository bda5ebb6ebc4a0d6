"""Reward candidates: the state interface, loading LLM code, the sandbox, built-in rewards.

Public API (see ``docs/reward_interface.md`` for the interface itself)::

    from evonav.rewards import (CandidateError, Candidate, load_candidate, extract_code,
                                SandboxPool, SandboxLimits, EvalResult, EpisodeBatch, smoke_test,
                                GuardedReward, apply_process_limits, sample_states,
                                SEED_REWARD_SOURCE, CROWDNAV_REWARD_SOURCE,
                                inst_traj_from_record, episode_rewards_inprocess)
"""

from evonav.rewards.builtin import (CROWDNAV_REWARD_SOURCE, SEED_REWARD_SOURCE,
                                    episode_rewards_inprocess, inst_traj_from_record)
from evonav.rewards.episodes import EpisodeBatch
from evonav.rewards.errors import KINDS, CandidateError
from evonav.rewards.loader import Candidate, extract_code, load_candidate
from evonav.rewards.samples import sample_states, synthetic_episode
from evonav.rewards.sandbox import (EvalResult, GuardedReward, SandboxLimits, SandboxPool,
                                    apply_process_limits, smoke_test)

__all__ = [
    "CandidateError", "KINDS", "Candidate", "extract_code", "load_candidate", "EpisodeBatch",
    "SandboxPool", "SandboxLimits", "EvalResult", "smoke_test", "GuardedReward",
    "apply_process_limits", "sample_states", "synthetic_episode", "SEED_REWARD_SOURCE",
    "CROWDNAV_REWARD_SOURCE", "inst_traj_from_record", "episode_rewards_inprocess",
]
