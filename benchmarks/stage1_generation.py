"""One Stage I generation at paper scale: 8 seed-like candidates scored by Score1 on a
100 x 10 trajectory dataset, through the sandboxed pool versus a plain single-process loop in
the same run.

    .venv/bin/python benchmarks/stage1_generation.py [--scenarios 100] [--trajectories 10]
                                                     [--candidates 8] [--workers 2]
                                                     [--dataset data/trajectories]

Rows:
  collect      time to collect the dataset (skipped when --dataset holds one of that size)
  plain        compile each candidate in this process, call it on every frame, Score1 (reference)
  sandbox      DatasetEvaluator: SandboxPool(workers) over the packed dataset, Score1
The target is sandbox <= 30 s for the generation on 2 cores.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from evonav.data.collect import collect_dataset
from evonav.data.dataset import TrajectoryDataset
from evonav.llm.base import OpContext
from evonav.llm.offline import OfflineProposer
from evonav.rewards.builtin import SEED_REWARD_SOURCE, compile_trusted, episode_rewards_inprocess
from evonav.rewards.sandbox import SandboxPool
from evonav.search.evaluate1 import DatasetEvaluator
from evonav.search.population import Individual
from evonav.search.score1 import Score1


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", type=int, default=100)
    ap.add_argument("--trajectories", type=int, default=10)
    ap.add_argument("--candidates", type=int, default=8)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--dataset", default="data/trajectories")
    args = ap.parse_args()

    rows = []
    ds = None
    meta = Path(args.dataset) / "random.meta.json"
    if meta.exists():
        ds = TrajectoryDataset.load(args.dataset, "random")
        if len(ds) < args.scenarios or len(ds.scenarios[0].episodes) != args.trajectories:
            ds = None
        else:
            ds = ds.subset(args.scenarios)
    if ds is None:
        t0 = time.perf_counter()
        ds = collect_dataset("random", args.scenarios, args.trajectories)
        rows.append(("collect", time.perf_counter() - t0, ds.num_frames()))
    frames = ds.num_frames()
    props = OfflineProposer(seed=0).initial_population(
        SEED_REWARD_SOURCE, args.candidates, context=OpContext(stage="bench", seed=0))
    sources = [p.source for p in props]

    # reference: a plain single-process loop (trusted, no sandbox)
    scorer = Score1(ds.scenario_frames())
    t0 = time.perf_counter()
    plain_scores = []
    for src in sources:
        fn = compile_trusted(src)
        rewards = [episode_rewards_inprocess(fn, e) for e in ds.episodes()]
        plain_scores.append(scorer(ds.group(rewards))[0])
    rows.append(("plain (1 process)", time.perf_counter() - t0, frames * len(sources)))

    with SandboxPool(args.workers) as pool:
        t0 = time.perf_counter()
        ev = DatasetEvaluator(ds, pool)
        setup = time.perf_counter() - t0
        inds = [Individual(id=f"c{k}", generation=0, source=s, func_name="compute_reward",
                           operation="initial") for k, s in enumerate(sources)]
        t0 = time.perf_counter()
        ev(inds)
        gen = time.perf_counter() - t0
    rows.append((f"sandbox ({args.workers} workers), pack+rules", setup, 0))
    rows.append((f"sandbox ({args.workers} workers), generation", gen, frames * len(sources)))
    assert all(i.failure is None for i in inds), [i.failure for i in inds]
    worst = max(abs(i.score - p) for i, p in zip(inds, plain_scores))

    print(f"dataset: {len(ds)} scenarios x {args.trajectories} trajectories, {frames} frames "
          f"(reward calls per candidate), {args.candidates} candidates")
    print(f"{'path':42s} {'seconds':>9s} {'calls/s':>10s}")
    for name, sec, calls in rows:
        rate = f"{calls / sec:10.0f}" if calls else f"{'':>10s}"
        print(f"{name:42s} {sec:9.2f} {rate}")
    print(f"max |Score1 sandbox - plain| = {worst:.2e}; target: generation <= 30 s")


if __name__ == "__main__":
    main()
