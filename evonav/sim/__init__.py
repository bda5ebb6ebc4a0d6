"""Crowd-navigation simulator (CrowdNav++ semantics, batched): ORCA crowd, circle-crossing
scenarios, SB3 VecEnv / gymnasium env, built-in and pluggable rewards, classical robot policies,
rollouts, metrics and rendering.

Core entry points::

    from evonav.sim import SimConfig, CrowdNavVecEnv, run_episodes, ORCAPolicy
    env = CrowdNavVecEnv(16, SimConfig.preset("random"), seed=0)
    records = run_episodes(ORCAPolicy(), seeds=range(100, 110), config=SimConfig())
"""

from .config import SimConfig
from .env import ENV_ID, CrowdNavEnv, CrowdNavVecEnv, SeedStream, observation_space
from .policies import (NoisyPolicy, ObsPolicy, ORCAPolicy, RobotPolicy, ScaledPolicy,
                       SocialForcePolicy, make_policy)
from .record import OUTCOMES, EpisodeRecord
from .rewards import CrowdNavReward, PythonReward, RewardFn, make_reward
from .rollout import run_episodes
from .world import World

__all__ = [
    "SimConfig", "World", "CrowdNavVecEnv", "CrowdNavEnv", "ENV_ID", "SeedStream",
    "observation_space", "RewardFn", "CrowdNavReward", "PythonReward", "make_reward",
    "RobotPolicy", "ORCAPolicy", "SocialForcePolicy", "NoisyPolicy", "ScaledPolicy", "ObsPolicy",
    "make_policy", "run_episodes", "EpisodeRecord", "OUTCOMES",
]
