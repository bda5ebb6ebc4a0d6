"""Evaluation runner: run a robot policy over a seed manifest, return the tidy episode table and
its summary (CrowdNav++ test protocol: test-phase env with ground-truth future predictions on).

    episodes, summary = evaluate_policy(policy, make_manifest("test", 500), SimConfig.preset("random"))

Results are deterministic: each episode depends only on its seed (the simulator guarantees it for
any batch position and batch size), and the rows come back in manifest order.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np
import pandas as pd

from evonav.sim.manifest import SeedManifest, check_distinct
from evonav.sim.metrics import INTRUSION_DIST, episodes_table, summarize
from evonav.sim.record import EpisodeRecord
from evonav.sim.rollout import DEFAULT_BATCH_SIZE


@dataclass
class Evaluation:
    """Everything one evaluation produced.

    Attributes:
        episodes: tidy per-episode table (:func:`evonav.sim.metrics.episodes_table`), manifest order.
        summary: :func:`evonav.sim.metrics.summarize` of ``episodes`` (one row per setting/policy/H).
        records: the EpisodeRecords (only when ``keep_records``; else empty).
        config: the SimConfig actually used (test phase, truth on).
    """

    episodes: pd.DataFrame
    summary: pd.DataFrame
    records: list[EpisodeRecord] = field(default_factory=list)
    config: Any = None


def eval_phase_config(sim_config: Any) -> Any:
    """``sim_config`` switched to CrowdNav++'s test phase: ground-truth futures computed every
    step (``compute_truth=True``, what ITR/SD need) and the danger term of the built-in reward
    judged on them (``danger_zone="future"``). The robot's own predictor is left unchanged."""
    return sim_config.replace(compute_truth=True, danger_zone="future")


def reset_starts(seeds: Sequence[int], sim_config: Any) -> list[np.ndarray]:
    """Robot start of the scenario with seed ``s + 1`` for each seed ``s``: where CrowdNav++'s
    auto-reset puts the robot after the episode (its reset seed is always the episode seed + 1),
    i.e. the end point of the path-length jump that ``crowdnav_compat`` reproduces."""
    from evonav.sim.scenarios import episode_rng, sample_robot

    return [sample_robot(episode_rng(int(s) + 1), sim_config)[0] for s in seeds]


def evaluate_episodes(policy: Any, seeds: SeedManifest | Sequence[int], sim_config: Any, *,
                      policy_name: str | None = None, batch_size: int = DEFAULT_BATCH_SIZE,
                      crowdnav_compat: bool = False, intrusion_dist: float = INTRUSION_DIST,
                      keep_records: bool = False, chunk_size: int = 256,
                      on_record: Callable[[EpisodeRecord], None] | None = None,
                      run_episodes: Callable[..., list[EpisodeRecord]] | None = None) -> Evaluation:
    """Run ``policy`` on every seed and compute the metrics.

    Args:
        policy: a robot policy accepted by :func:`evonav.sim.rollout.run_episodes`.
        seeds: scenario seeds (a :class:`SeedManifest` or a list); must be distinct unless the
            manifest allows duplicates (the CrowdNav++ replay list).
        sim_config: a :class:`evonav.sim.config.SimConfig`; switched to the test phase with
            :func:`eval_phase_config`.
        policy_name: written into the ``policy`` column (default: the records' own name, else
            the policy's class name).
        batch_size: environments stepped together (does not change results).
        crowdnav_compat: CrowdNav++'s path length (reset jump) and NT = time limit without
            successes (see :mod:`evonav.sim.metrics`).
        intrusion_dist: ITR / SD distance threshold (m, centre to centre).
        keep_records: return the EpisodeRecords too (memory: ~0.7 MB per 200-step episode
            with 20 humans).
        chunk_size: seeds handed to the rollout at a time; records of a finished chunk are
            dropped after their metrics are taken (unless ``keep_records``), bounding memory.
        on_record: called with each record in manifest order (e.g. to render some of them).
        run_episodes: the rollout function (default :func:`evonav.sim.rollout.run_episodes`).

    Returns:
        :class:`Evaluation` (episodes table, summary, optional records, config used).
    """
    if run_episodes is None:
        from evonav.sim.rollout import run_episodes

    def rollout(chunk: list[int], cfgs: list[Any]) -> list[list[EpisodeRecord]]:
        return [run_episodes(policy, chunk, cfgs[0], batch_size=batch_size, record=True)]

    return _evaluate(policy, seeds, [sim_config], rollout, policy_name=policy_name,
                     batch_size=batch_size, crowdnav_compat=crowdnav_compat,
                     intrusion_dist=intrusion_dist, keep_records=keep_records,
                     chunk_size=chunk_size, on_record=on_record)[0]


def evaluate_episode_groups(policy: Any, seeds: SeedManifest | Sequence[int],
                            sim_configs: Sequence[Any], *, batch_size: int = DEFAULT_BATCH_SIZE,
                            **kwargs: Any) -> list[Evaluation]:
    """:func:`evaluate_episodes` of the same seeds under several configs (e.g. crowd sizes),
    played in lock step (:func:`evonav.sim.rollout.run_episode_groups`): one
    :class:`Evaluation` per config, the same ones the separate calls give. With more than one
    config ``policy`` must act on observations only (``acts_on_observations``); keyword
    arguments as :func:`evaluate_episodes` (no ``run_episodes``; ``batch_size`` defaults to
    :data:`evonav.sim.rollout.DEFAULT_BATCH_SIZE` as there, and trained-policy evaluations pass
    params ``eval.batch_size``). Memory: the records of one chunk of seeds under every config
    are held at once (``chunk_size`` x configs episodes)."""
    from evonav.sim.rollout import run_episode_groups

    def rollout(chunk: list[int], cfgs: list[Any]) -> list[list[EpisodeRecord]]:
        return run_episode_groups(policy, [(chunk, c) for c in cfgs], batch_size=batch_size)

    return _evaluate(policy, seeds, list(sim_configs), rollout, batch_size=batch_size, **kwargs)


def _evaluate(policy: Any, seeds: SeedManifest | Sequence[int], sim_configs: list[Any],
              rollout: Callable[[list[int], list[Any]], list[list[EpisodeRecord]]], *,
              policy_name: str | None = None, batch_size: int = DEFAULT_BATCH_SIZE,
              crowdnav_compat: bool = False, intrusion_dist: float = INTRUSION_DIST,
              keep_records: bool = False, chunk_size: int = 256,
              on_record: Callable[[EpisodeRecord], None] | None = None) -> list[Evaluation]:
    """The body of :func:`evaluate_episodes` for one or more configs (one rollout call per chunk
    of seeds plays every config)."""
    if isinstance(seeds, SeedManifest):
        seed_list = list(seeds.seeds)
    else:
        seed_list = [int(s) for s in seeds]
        check_distinct(seed_list)
    if not seed_list:
        raise ValueError("no seeds to evaluate")
    if not sim_configs:
        raise ValueError("no simulator configs to evaluate")
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    if chunk_size < 1:
        raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
    cfgs = [eval_phase_config(c) for c in sim_configs]
    next_starts = [reset_starts(seed_list, c) if crowdnav_compat else None for c in cfgs]
    kept: list[list[EpisodeRecord]] = [[] for _ in cfgs]
    tables: list[list[pd.DataFrame]] = [[] for _ in cfgs]
    for lo in range(0, len(seed_list), chunk_size):
        chunk = seed_list[lo:lo + chunk_size]
        per_cfg = rollout(chunk, cfgs)
        for g, records in enumerate(per_cfg):
            if len(records) != len(chunk):
                raise RuntimeError(f"rollout returned {len(records)} episodes for {len(chunk)} "
                                   "seeds")
            if [int(r.seed) for r in records] != chunk:
                raise RuntimeError("rollout returned episodes out of seed order")
            name = policy_name or records[0].policy or type(policy).__name__
            for r in records:
                if policy_name or not r.policy:
                    r.policy = name
                if on_record is not None:
                    on_record(r)
            ns = next_starts[g]
            tables[g].append(episodes_table(
                records, intrusion_dist=intrusion_dist, crowdnav_compat=crowdnav_compat,
                next_starts=None if ns is None else ns[lo:lo + chunk_size]))
            if keep_records:
                kept[g].extend(records)
        del per_cfg
    out = []
    for g, cfg in enumerate(cfgs):
        df = pd.concat(tables[g], ignore_index=True)
        out.append(Evaluation(episodes=df, summary=summarize(df, crowdnav_compat=crowdnav_compat),
                              records=kept[g], config=cfg))
    return out


def evaluate_policy(policy: Any, manifest_seeds: SeedManifest | Sequence[int], sim_config: Any,
                    **kwargs: Any) -> tuple[pd.DataFrame, pd.DataFrame]:
    """:func:`evaluate_episodes` returning just ``(episodes_df, summary)``."""
    ev = evaluate_episodes(policy, manifest_seeds, sim_config, **kwargs)
    return ev.episodes, ev.summary
