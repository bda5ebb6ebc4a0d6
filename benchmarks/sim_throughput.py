"""Simulator throughput: env-steps/s of CrowdNavVecEnv vs pyrvo's C++ RVO2 driven from Python.

    .venv/bin/python benchmarks/sim_throughput.py [--steps 1500] [--repeats 3] [--humans 20]

Rows, for batch sizes 1, 16, 64 at H humans:
* ours/train: ``CrowdNavVecEnv`` stepped with random actions U(-1, 1)^2, constant-velocity
  predictions, CrowdNav++ reward, observations, auto-resets (the whole env step).
* ours/test: the same with ground-truth 5-step ORCA futures every step, the future danger zone and
  EpisodeRecord recording (what evaluation runs).
* pyrvo/train (reference): the crowd alone, one ``pyrvo.RVOSimulator`` (20 agents) per env, a
  Python loop setting preferred velocities, one ``do_step`` per step. No observation or reward.
* pyrvo/test (reference): + the 5-step truth rollout (save state, 5 ``do_step``, restore).
Numbers are medians over repeats, numba compilation excluded (warm-up run first).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from evonav.sim.config import SimConfig
from evonav.sim.env import CrowdNavVecEnv
from evonav.sim.scenarios import episode_rng, initial_scene


def bench_ours(batch: int, steps: int, cfg: SimConfig, record: bool) -> float:
    env = CrowdNavVecEnv(batch, cfg, seed=0, record=record)
    env.reset()
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, (steps, batch, 2))
    t0 = time.perf_counter()
    for k in range(steps):
        env.step(acts[k])
        if record and k % 50 == 0:
            env.pop_records()
    dt = time.perf_counter() - t0
    return steps * batch / dt


def bench_pyrvo(batch: int, steps: int, cfg: SimConfig, truth: bool) -> float:
    import pyrvo

    h = cfg.human_num
    sims, goals = [], []
    for b in range(batch):
        sc = initial_scene(episode_rng(1000 + b), cfg)
        s = pyrvo.RVOSimulator(cfg.dt, 10.0, h - 1, cfg.orca_time_horizon,
                               cfg.orca_time_horizon_obst, 0.46, 1.0)
        for i in range(h):
            s.add_agent(tuple(sc.pos[i]), float(sc.nd_draws[i]) if cfg.randomize_attributes
                        else 10.0, h - 1, cfg.orca_time_horizon, cfg.orca_time_horizon_obst,
                        float(sc.radius[i] + cfg.orca_pad), float(sc.v_pref[i]), (0.0, 0.0))
        sims.append(s)
        goals.append(sc.goal)

    def set_pref(s, g):
        for i in range(h):
            p = s.get_agent_position(i)
            dx, dy = g[i, 0] - p.x, g[i, 1] - p.y
            d = (dx * dx + dy * dy) ** 0.5
            s.set_agent_pref_velocity(i, (dx / d, dy / d) if d > 1 else (dx, dy))

    t0 = time.perf_counter()
    for _ in range(steps):
        for s, g in zip(sims, goals):
            if truth:
                pos = [s.get_agent_position(i).to_tuple() for i in range(h)]
                vel = [s.get_agent_velocity(i).to_tuple() for i in range(h)]
                for _k in range(cfg.predict_steps):
                    set_pref(s, g)
                    s.do_step()
                for i in range(h):
                    s.set_agent_position(i, pos[i])
                    s.set_agent_velocity(i, vel[i])
            set_pref(s, g)
            s.do_step()
    dt = time.perf_counter() - t0
    return steps * batch / dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1500, help="vec-env steps per measurement")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--humans", type=int, default=20)
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 16, 64])
    args = ap.parse_args()
    train = SimConfig(human_num=args.humans)
    test = train.replace(compute_truth=True, danger_zone="future")
    bench_ours(2, 30, train, False)      # numba warm-up (cached compile)
    bench_ours(2, 30, test, True)
    rows = []
    for b in args.batches:
        steps = max(50, args.steps // max(1, b // 4)) if b > 4 else args.steps
        ref_steps = max(20, steps // 4)
        res = {}
        for name, fn in (("ours/train", lambda: bench_ours(b, steps, train, False)),
                         ("ours/test", lambda: bench_ours(b, steps, test, True)),
                         ("pyrvo/train", lambda: bench_pyrvo(b, ref_steps, train, False)),
                         ("pyrvo/test", lambda: bench_pyrvo(b, ref_steps, train, True))):
            res[name] = float(np.median([fn() for _ in range(args.repeats)]))
        rows.append((b, res))
    print(f"env-steps/s, H={args.humans}, median of {args.repeats} (numba warm)")
    print(f"{'batch':>5} | {'ours/train':>11} {'pyrvo/train':>11} {'ratio':>6} | "
          f"{'ours/test':>10} {'pyrvo/test':>10} {'ratio':>6}")
    for b, r in rows:
        print(f"{b:>5} | {r['ours/train']:>11,.0f} {r['pyrvo/train']:>11,.0f} "
              f"{r['ours/train'] / r['pyrvo/train']:>6.1f} | {r['ours/test']:>10,.0f} "
              f"{r['pyrvo/test']:>10,.0f} {r['ours/test'] / r['pyrvo/test']:>6.1f}")
    print("targets (2 cores): >= 20,000 train and >= 5,000 test env-steps/s at batch 16")


if __name__ == "__main__":
    main()
