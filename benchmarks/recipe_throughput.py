"""Training throughput of the 20-human recipes, same run: env-steps per CPU-second of
``train_candidate`` (the real training path) for today's ``ppo_laptop`` (16 envs x 64 steps) and
the rows of ``benchmarks/crowd_recipe.py``, interleaved over ``--repeats`` so machine load
hits every row alike.

    .venv/bin/python benchmarks/recipe_throughput.py
    .venv/bin/python benchmarks/recipe_throughput.py --rows base,shape_128x16_e2 --steps 65536

Each measurement trains a fresh model (seed = repeat) for ``--steps`` env-steps at 20 humans,
CrowdNav++'s reward, one torch thread, after one untimed warm-up training per row (numba caches,
allocator); CPU-seconds are the training process's own (``TrainResult.cpu_s``). Crowd rows
(curriculum / mixed) are timed in their first phase unless ``--phase`` picks another, since the
crowd size changes the cost per step. The ratio column divides each row's median by ``base``'s.
Results are appended to ``benchmarks/results/recipe_throughput.txt``. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from crowd_recipe import ROWS, algo_of, policy_of  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def measure(row: str, steps: int, seed: int, phase: int) -> tuple[float, float]:
    """(env-steps per CPU-s, CPU-s) of one training of ``row``."""
    from evonav.rl.crowd import parse_schedule
    from evonav.rl.train import train_candidate
    from evonav.sim.config import SimConfig

    crowd = parse_schedule(ROWS[row][1])
    if crowd is not None:  # time one phase: that phase's split from step 0
        crowd = parse_schedule([{"from": 0, "humans": dict(crowd.phases[min(phase, len(
            crowd.phases) - 1)].mix)}])
    with tempfile.TemporaryDirectory(dir=os.environ.get("TMPDIR")) as d:
        r = train_candidate("crowdnav", algo_of(row), policy_of(row), SimConfig(human_num=20),
                            steps, seed, d, log_formats=(), save_model=False, crowd=crowd)
    assert r.ok, r.failure
    return r.env_steps / r.cpu_s, r.cpu_s


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rows", default="base,shape_64x16,shape_128x16,shape_256x8,shape_128x16_mb512,"
                                      "shape_128x16_e2,mix_5_10_20")
    ap.add_argument("--steps", type=int, default=32768)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--phase", type=int, default=0)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "recipe_throughput.txt"))
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    rows = [r.strip() for r in args.rows.split(",")]
    if "base" not in rows:
        rows.insert(0, "base")
    for r in rows:  # warm-up
        measure(r, 4096, 0, args.phase)
    rates: dict[str, list[float]] = {r: [] for r in rows}
    for rep in range(args.repeats):
        for r in rows:
            rate, _ = measure(r, args.steps, rep, args.phase)
            rates[r].append(rate)
            print(f"repeat {rep} {r:<20} {rate:8,.0f} env-steps/CPU-s", flush=True)
    base = float(np.median(rates["base"]))
    load = os.getloadavg()[0]
    lines = [f"# {time.strftime('%Y-%m-%d %H:%M')} {' '.join(sys.argv[1:]) or '(defaults)'}; "
             f"{args.steps} env-steps x {args.repeats} repeats per row, 20 humans, 1 torch thread, "
             f"load {load:.1f} at the end (2 cores)",
             f"{'row':<20} {'median':>8} {'min':>8} {'max':>8} {'ratio':>6}  what"]
    for r in rows:
        x = rates[r]
        lines.append(f"{r:<20} {np.median(x):>8,.0f} {min(x):>8,.0f} {max(x):>8,.0f} "
                     f"{np.median(x) / base:>6.2f}  {ROWS[r][2]}")
    text = "\n".join(lines) + "\n"
    print(text)
    with open(args.out, "a") as f:
        f.write(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
