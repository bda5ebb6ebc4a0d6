"""What a candidate reward adds to each env-step of RL training: the simulator stepping 16 envs
at 20 humans with CrowdNav++'s built-in (numba) reward against the same rollout with candidate
rewards called through :class:`~evonav.rewards.guarded.GuardedReward`, measured in one run.

    .venv/bin/python benchmarks/env_reward_cost.py [--steps 400] [--repeats 5] [--rewards ...]

Rows, per reward (CPU µs per env-step, best of ``repeats``, interleaved so that a busy machine
slows every row alike):

  builtin       ``reward="crowdnav"``: the same-run reference (no Python per env)
  guard, owned  the training path: the simulator builds ``world.inst(b, copy=True)`` once and
                calls ``GuardedReward.call_owned`` (one private copy of the state)
  guard, views  the guard behind a plain callable, so the simulator hands it views and the guard
                copies them itself (the path before the owned copy; the same rewards, checked)
  plain fn      the candidate's function with no guard, on views (what the code itself costs)

``extra`` is a row minus ``builtin``: the per-env-step cost of a candidate reward. The candidate
rewards come from ``evonav/search/reward_set.py`` (their own numpy code differs in cost). Nothing is
asserted.

``--train REWARD --train-steps N`` instead trains one policy with the laptop Stage III recipe
(``ppo_crowd_e1`` / ``crowdnav_laptop_w64``, curriculum 5 -> 10 -> 20, one torch thread, seed 0)
for N env-steps on that reward (a name of the set, ``crowdnav`` for the built-in one, or
``file:PATH``) and prints its CPU seconds: what a whole training pays. To compare two versions of
the code, run it once per checkout at the same time, one per core, with ``PYTHONPATH`` set to the
checkout (``--label`` names the row)::

    PYTHONPATH=/path/to/old .venv/bin/python benchmarks/env_reward_cost.py --train seed \
        --train-steps 1000000 --label old &
    .venv/bin/python benchmarks/env_reward_cost.py --train seed --train-steps 1000000 --label new
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from evonav.search.reward_set import extended_set  # noqa: E402

from evonav.rewards.builtin import compile_trusted  # noqa: E402
from evonav.rewards.loader import load_candidate  # noqa: E402
from evonav.rewards.sandbox import GuardedReward  # noqa: E402
from evonav.sim.config import SimConfig  # noqa: E402
from evonav.sim.env import CrowdNavVecEnv  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "env_reward_cost.txt"


def rollout(reward, steps: int, envs: int, humans: int) -> tuple[float, np.ndarray]:
    """CPU µs per env-step of ``steps`` vector steps with fixed random actions, and the rewards."""
    env = CrowdNavVecEnv(envs, SimConfig(human_num=humans), reward=reward, seed=0)
    env.reset()
    acts = np.random.default_rng(0).uniform(-1, 1, size=(steps, envs, 2)).astype(np.float32)
    out = []
    t0 = time.process_time()
    for a in acts:
        env.step_async(a)
        out.append(env.step_wait()[1])
    return (time.process_time() - t0) / (steps * envs) * 1e6, np.concatenate(out)


def train_once(reward: str, steps: int, label: str, out: str) -> int:
    """One laptop-recipe training on ``reward`` (see the module docstring); appends a row to ``out``."""
    import tempfile

    import evonav
    import torch

    from evonav.rl.train import train_candidate

    torch.set_num_threads(1)
    lib = extended_set()
    with tempfile.TemporaryDirectory(dir=os.environ.get("TMPDIR")) as d:
        spec = reward
        if reward in lib and reward != "crowdnav":
            src = Path(d) / f"{reward.replace('+', '_')}.py"
            src.write_text(lib[reward])
            spec = f"file:{src}"
        t0 = time.process_time()
        r = train_candidate(spec, "ppo_crowd_e1", "crowdnav_laptop_w64", SimConfig(human_num=20),
                            steps, 0, Path(d) / "run", log_formats=(), save_model=False,
                            crowd="0:5;20%:10;40%:20")
        cpu = time.process_time() - t0
    if r.failure:
        raise SystemExit(f"training failed: {r.failure}")
    line = (f"{time.strftime('%Y-%m-%d %H:%M')} train {reward} [{label or 'this checkout'}: "
            f"{Path(evonav.__file__).resolve().parent.parent}] {r.env_steps:,} env-steps in "
            f"{cpu:.1f} CPU-s = {r.env_steps / cpu:,.0f} env-steps per CPU-s, load "
            f"{os.getloadavg()[0]:.1f}")
    print(line)
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    with open(out, "a") as f:
        f.write(line + "\n")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--envs", type=int, default=16)
    ap.add_argument("--humans", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--rewards", nargs="+", default=["seed", "seed+safety_exp", "expert_v4",
                                                     "random_neutral_1"])
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--train", default=None, help="train one policy on this reward instead")
    ap.add_argument("--train-steps", type=int, default=1_000_000)
    ap.add_argument("--label", default="")
    args = ap.parse_args(argv)
    if args.train:
        return train_once(args.train, args.train_steps, args.label, args.out)
    lib = extended_set()
    unknown = [n for n in args.rewards if n not in lib]
    if unknown:
        ap.error(f"unknown rewards {unknown}; choose from {sorted(lib)}")

    lines = [f"# {time.strftime('%Y-%m-%d %H:%M')} env_reward_cost {' '.join(sys.argv[1:])}; "
             f"{args.envs} envs x {args.steps} steps at H = {args.humans}, best of "
             f"{args.repeats}, load {os.getloadavg()[0]:.1f} (2 cores)",
             f"{'reward':18s} {'row':13s} {'us/env-step':>11s} {'extra':>8s}"]
    for name in args.rewards:
        cand = load_candidate(lib[name])
        guard = GuardedReward(cand)
        plain = compile_trusted(lib[name])
        rows = {"builtin": lambda: "crowdnav", "guard, owned": lambda: guard,
                "guard, views": lambda: (lambda i, t: guard(i, t)),
                "plain fn": lambda: (lambda i, t: plain(i, t))}
        best = {k: float("inf") for k in rows}
        got: dict[str, np.ndarray] = {}
        for _ in range(args.repeats):
            for k, make in rows.items():
                us, r = rollout(make(), args.steps, args.envs, args.humans)
                best[k] = min(best[k], us)
                got[k] = r
        if not np.array_equal(got["guard, owned"], got["guard, views"]):
            raise SystemExit(f"{name}: the owned and the views path gave different rewards")
        for k in rows:
            extra = "" if k == "builtin" else f"{best[k] - best['builtin']:8.1f}"
            lines.append(f"{name:18s} {k:13s} {best[k]:11.1f} {extra:>8s}")
    text = "\n".join(lines) + "\n"
    print(text, end="")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "a") as f:
        f.write(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
