"""Run a robot policy over a list of scenario seeds and return the episodes as records.

``run_episodes(policy, seeds, config)`` is deterministic for a given seed list and independent of
``batch_size``: each episode depends only on its seed (scenario stream and ``policy_rng(i)`` are
per env), and records come back in seed order. ``run_episode_groups`` plays several
``(seeds, config)`` groups (e.g. the same seeds at several crowd sizes) in lock step, so that a
policy acting on observations batches all of them in one call per step.
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from .config import SimConfig
from .policies import RobotPolicy, make_policy
from .record import EpisodeRecord
from .rewards import RewardFn, make_reward
from .world import World

#: Envs stepped together when the caller names no batch size (speed and memory only, never
#: results); the one default of :func:`run_episodes`, :func:`run_episode_groups` and the
#: :mod:`evonav.sim.evaluate` runners. Trained-policy evaluations pass params
#: ``eval.batch_size`` instead (:data:`evonav.rl.evaluate.DEFAULT_BATCH_SIZE`).
DEFAULT_BATCH_SIZE = 16


class WorldGroup:
    """Several worlds seen as one batch of env slots by a policy that acts on observations only.

    Slot ``n`` of the group is slot ``n - offsets[g]`` of world ``g``. Offers what such a policy
    reads: ``num_envs``, ``active`` (concatenated, a copy) and ``observe(env_ids)`` (rows of the
    worlds' observations, concatenated in ``env_ids`` order; all worlds must share
    ``max_human_num`` and ``predict_steps``, i.e. the observation shape).
    """

    def __init__(self, worlds: Sequence[World]) -> None:
        shapes = {(w.config.max_human_num, w.config.predict_steps) for w in worlds}
        if len(shapes) != 1:
            raise ValueError(f"worlds of a group must share the observation shape, got {shapes}")
        self.worlds = list(worlds)
        self.offsets = np.cumsum([0] + [w.num_envs for w in worlds])
        self.num_envs = int(self.offsets[-1])

    @property
    def active(self) -> np.ndarray:
        return np.concatenate([w.active for w in self.worlds])

    def observe(self, env_ids: Sequence[int] | np.ndarray | None = None) -> dict[str, np.ndarray]:
        ids = (np.arange(self.num_envs) if env_ids is None
               else np.asarray(env_ids, dtype=np.int64).reshape(-1))
        g = np.searchsorted(self.offsets, ids, side="right") - 1
        parts = [(np.flatnonzero(g == k), w.observe(ids[g == k] - self.offsets[k]))
                 for k, w in enumerate(self.worlds) if np.any(g == k)]
        if len(parts) == 1:
            return parts[0][1]
        out = {}
        for key in parts[0][1]:
            first = parts[0][1][key]
            arr = np.empty((ids.size,) + first.shape[1:], first.dtype)
            for rows, obs in parts:
                arr[rows] = obs[key]
            out[key] = arr
        return out


def run_episodes(policy: RobotPolicy | str, seeds: Sequence[int], config: SimConfig | None = None,
                 batch_size: int = DEFAULT_BATCH_SIZE, record: bool = True,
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
    return run_episode_groups(policy, [(seeds, config or SimConfig())], batch_size=batch_size,
                              reward=reward, on_record=on_record)[0]


def run_episode_groups(policy: RobotPolicy | str,
                       groups: Sequence[tuple[Sequence[int], SimConfig]],
                       batch_size: int = DEFAULT_BATCH_SIZE,
                       reward: RewardFn | Callable | str | None = None,
                       on_record: Callable[[EpisodeRecord], None] | None = None
                       ) -> list[list[EpisodeRecord]]:
    """:func:`run_episodes` for several ``(seeds, config)`` groups in lock step (e.g. the same
    seeds at several crowd sizes), each in its own world of ``min(batch_size, len(seeds))``
    slots, so that the policy acts on all groups' slots in one call.

    With more than one group the policy sees a :class:`WorldGroup` and must act on
    observations only (``policy.acts_on_observations`` true, e.g. a trained policy); a single
    group's policy gets the world itself. Returns one record list per group, in seed order.
    """
    if isinstance(policy, str):
        policy = make_policy(policy)
    if int(batch_size) < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    groups = [([int(s) for s in seeds], cfg) for seeds, cfg in groups]
    results: list[list[EpisodeRecord | None]] = [[None] * len(sd) for sd, _ in groups]
    live = [g for g, (sd, _) in enumerate(groups) if sd]
    if not live:
        return [[] for _ in groups]
    if len(live) > 1 and not getattr(policy, "acts_on_observations", False):
        raise ValueError("several groups need a policy that acts on observations only "
                         "(acts_on_observations = True)")
    worlds = {g: World(groups[g][1], min(int(batch_size), len(groups[g][0])), record=True)
              for g in live}
    view: World | WorldGroup = (worlds[live[0]] if len(live) == 1
                                else WorldGroup([worlds[g] for g in live]))
    offset = {g: (0 if len(live) == 1 else int(view.offsets[k])) for k, g in enumerate(live)}
    rews = {g: make_reward(reward) for g in live}
    name = getattr(policy, "name", type(policy).__name__)
    slot_job = {g: np.full(worlds[g].num_envs, -1, np.int64) for g in live}
    nxt = dict.fromkeys(live, 0)

    def start(g: int, ids: list[int]) -> None:
        world, seeds, jobs = worlds[g], groups[g][0], slot_job[g]
        go, sd = [], []
        for i in ids:
            if nxt[g] < len(seeds):
                jobs[i] = nxt[g]
                go.append(i)
                sd.append(seeds[nxt[g]])
                nxt[g] += 1
            else:
                jobs[i] = -1
        if go:
            arr = np.asarray(go, dtype=np.int64)
            world.reset(arr, sd)
            rews[g].reset(world, arr)
            policy.reset(view, arr + offset[g])
        rest = [i for i in ids if jobs[i] < 0]
        if rest:
            world.deactivate(rest)

    for g in live:
        start(g, list(range(worlds[g].num_envs)))
    while any(worlds[g].active.any() for g in live):
        actions = np.asarray(policy.act(view), dtype=np.float64)
        if actions.shape != (view.num_envs, 2):
            raise ValueError(f"policy {name!r} returned shape {actions.shape}, "
                             f"expected {(view.num_envs, 2)}")
        for g in live:
            world = worlds[g]
            if not world.active.any():
                continue
            b = world.num_envs
            ids = np.nonzero(world.active)[0]
            world.step(actions[offset[g]:offset[g] + b])
            r = np.zeros(b)
            r[ids] = rews[g](world, ids)
            world.set_rewards(r)
            done = np.nonzero(world.active & world.done)[0].tolist()
            for i in done:
                rec = world.episode_record(i, policy=name)
                results[g][slot_job[g][i]] = rec
                if on_record is not None:
                    on_record(rec)
            if done:
                start(g, done)
    assert all(r is not None for res in results for r in res)
    return results  # type: ignore[return-value]
