"""Run a robot policy over a list of scenario seeds and return the episodes as records.

``run_episodes(policy, seeds, config)`` is deterministic for a given seed list and independent of
``batch_size``: each episode depends only on its seed (scenario stream and ``policy_rng(i)`` are
per env), and records come back in seed order.
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from .config import SimConfig
from .policies import RobotPolicy, make_policy
from .record import EpisodeRecord
from .rewards import RewardFn, make_reward
from .world import World


def run_episodes(policy: RobotPolicy | str, seeds: Sequence[int], config: SimConfig | None = None,
                 batch_size: int = 16, record: bool = True,
                 reward: RewardFn | Callable | str | None = None,
                 on_record: Callable[[EpisodeRecord], None] | None = None) -> list[EpisodeRecord]:
    """Play one episode per seed with ``policy`` and return their :class:`EpisodeRecord` s.

    Args:
        policy: a :class:`RobotPolicy` or a classical policy name ("orca", "social_force").
        seeds: scenario seeds, one episode each (duplicates allowed).
        config: the :class:`SimConfig` (default preset ``random``).
        batch_size: envs stepped together (only affects speed).
        record: must be True (records are what this returns); kept for API symmetry.
        reward: the per-step reward stored in the records (default: CrowdNav++'s).
        on_record: called with each finished record (in completion order).

    Returns:
        list of records, ``records[n].seed == seeds[n]``.
    """
    if not record:
        raise ValueError("run_episodes returns EpisodeRecords; record=False is not supported")
    config = config or SimConfig()
    if isinstance(policy, str):
        policy = make_policy(policy)
    seeds = [int(s) for s in seeds]
    if not seeds:
        return []
    if int(batch_size) < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    b = min(int(batch_size), len(seeds))
    world = World(config, b, record=True)
    rew = make_reward(reward)
    name = getattr(policy, "name", type(policy).__name__)
    slot_job = np.full(b, -1, np.int64)
    results: list[EpisodeRecord | None] = [None] * len(seeds)
    nxt = 0

    def start(ids: list[int]) -> None:
        nonlocal nxt
        go, sd = [], []
        for i in ids:
            if nxt < len(seeds):
                slot_job[i] = nxt
                go.append(i)
                sd.append(seeds[nxt])
                nxt += 1
            else:
                slot_job[i] = -1
        if go:
            arr = np.asarray(go, dtype=np.int64)
            world.reset(arr, sd)
            rew.reset(world, arr)
            policy.reset(world, arr)
        rest = [i for i in ids if slot_job[i] < 0]
        if rest:
            world.deactivate(rest)

    start(list(range(b)))
    while world.active.any():
        ids = np.nonzero(world.active)[0]
        actions = np.asarray(policy.act(world), dtype=np.float64)
        if actions.shape != (b, 2):
            raise ValueError(f"policy {name!r} returned shape {actions.shape}, expected {(b, 2)}")
        world.step(actions)
        r = np.zeros(b)
        r[ids] = rew(world, ids)
        world.set_rewards(r)
        done = np.nonzero(world.active & world.done)[0].tolist()
        for i in done:
            rec = world.episode_record(i, policy=name)
            results[slot_job[i]] = rec
            if on_record is not None:
                on_record(rec)
        if done:
            start(done)
    assert all(r is not None for r in results)
    return results  # type: ignore[return-value]
