"""Where a PPO training's CPU time goes, per recipe: rollout (simulator, policy forward, SB3's
wrappers and buffer) against update (forward, backward, gradient clipping, Adam).

    .venv/bin/python benchmarks/training_profile.py                     # base and 128 x 16
    .venv/bin/python benchmarks/training_profile.py --rows base --steps 32768

Each row trains the laptop network at 20 humans (CrowdNav++'s reward, one torch thread) under
``cProfile`` with a CPU-time clock, after an untimed warm-up training, and reports the cumulative
CPU time of the functions below as a share of the total and in µs per env-step. It answers
whether a faster rollout collector can speed training up: the rollout's share bounds what any
collector can gain (issue 25, item 2). Profiling adds overhead to every Python call, so the
absolute rates are lower than ``recipe_throughput.py``'s; the shares are what to read.
Nothing is asserted.
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from crowd_recipe import ROWS, algo_of  # noqa: E402

#: label -> (file suffix, function name) of the SB3 / evonav functions whose cumulative time is read
PARTS = {
    "rollout (collect_rollouts)": ("on_policy_algorithm.py", "collect_rollouts"),
    "  simulator step (CrowdNavVecEnv.step_wait)": ("evonav/sim/env.py", "step_wait"),
    "  policy forward (no grad)": ("stable_baselines3/common/policies.py", "forward"),
    "update (PPO.train)": ("ppo/ppo.py", "train"),
    "  evaluate_actions (forward)": ("stable_baselines3/common/policies.py", "evaluate_actions"),
    "  backward": ("torch/_tensor.py", "backward"),
    "  clip_grad_norm_": ("torch/nn/utils/clip_grad.py", "clip_grad_norm_"),
    "  Adam step": ("torch/optim/adam.py", "step"),
}


def profile_row(row: str, steps: int) -> tuple[dict[str, float], float, int]:
    import torch

    from evonav.rl.train import train_candidate
    from evonav.sim.config import SimConfig

    torch.set_num_threads(1)
    kw = dict(log_formats=(), save_model=False)
    with tempfile.TemporaryDirectory(dir=os.environ.get("TMPDIR")) as d:
        train_candidate("crowdnav", algo_of(row), "crowdnav_laptop", SimConfig(human_num=20), 4096,
                        0, Path(d) / "w", **kw)
        pr = cProfile.Profile(time.process_time)
        pr.enable()
        r = train_candidate("crowdnav", algo_of(row), "crowdnav_laptop", SimConfig(human_num=20),
                            steps, 0, Path(d) / "r", **kw)
        pr.disable()
    stats = pstats.Stats(pr).stats  # (file, line, name) -> (cc, nc, tt, ct, callers)
    total = sum(v[2] for v in stats.values())
    out = {}
    for label, (suffix, name) in PARTS.items():
        out[label] = max((v[3] for (f, _, n), v in stats.items()
                          if n == name and f.replace(os.sep, "/").endswith(suffix)), default=0.0)
    return out, total, r.env_steps


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rows", default="base,shape_128x16")
    ap.add_argument("--steps", type=int, default=16384)
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" /
                                         "training_profile.txt"))
    args = ap.parse_args(argv)
    lines = [f"# {time.strftime('%Y-%m-%d %H:%M')} training_profile {' '.join(sys.argv[1:])}; "
             f"{args.steps} env-steps per row, 20 humans, 1 torch thread, load "
             f"{os.getloadavg()[0]:.1f} (2 cores)"]
    for row in [r.strip() for r in args.rows.split(",")]:
        parts, total, steps = profile_row(row, args.steps)
        lines.append(f"\n{row}: {ROWS[row][2]}; {steps} env-steps, {total:.2f} CPU-s profiled "
                     f"({steps / total:,.0f} env-steps/CPU-s under the profiler)")
        lines.append(f"  {'part':<46} {'share':>6} {'µs/env-step':>12}")
        for label, ct in parts.items():
            lines.append(f"  {label:<46} {ct / total:>6.1%} {ct / steps * 1e6:>12.1f}")
    text = "\n".join(lines) + "\n"
    print(text)
    with open(args.out, "a") as f:
        f.write(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
