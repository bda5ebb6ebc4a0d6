"""Training throughput with Dict vs flat observations (the ``flat_obs`` option, evonav.rl.flatobs),
same policy, recipe, seed and budget, in the same run.

    .venv/bin/python benchmarks/flat_obs.py                        # laptop width, 3 x 16,384 steps each
    .venv/bin/python benchmarks/flat_obs.py --quick                # 3 x 4,096 steps each
    .venv/bin/python benchmarks/flat_obs.py --policy crowdnav_paper_ff --algo ppo_paper --steps 1920
    .venv/bin/python benchmarks/flat_obs.py --quick --device cuda  # benchmarks/gpu_check.sh runs this

Each measurement builds a fresh model on ``CrowdNavVecEnv`` (20 humans, CrowdNav++ reward) with the
training's own wrappers (VecMonitor, robot history, reward scaling of the recipe; plus
``FlatObsVecEnv`` for "flat"), runs one warm-up rollout, then times ``model.learn(steps)`` with the
wall clock and the process's CPU time (env-steps per CPU-second moves less with the load of other
processes on a shared machine); ``model.train`` (the PPO update) is timed separately, the rest
(wall) is the rollout. The
layouts alternate (dict, flat, dict, flat, ...) so machine load hits both alike; the table gives
every repeat and the median ratio. Since the option does not change what is computed, the two
layouts must end with bit-identical weights: that is checked and printed too (on CPU; CUDA kernels
need not be deterministic). One torch thread
unless ``--threads``. Nothing is asserted about speed.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time


def measure(policy: str, algo: str, steps: int, flat: bool, seed: int = 0,
            humans: int = 20, device: str = "cpu", bf16: bool = False) -> dict[str, float | object]:
    """One timed ``learn``: env-steps/s, wall s, update s, steps and the final state dict
    (``bf16``: the attention extractor under bf16 autocast, :mod:`evonav.rl.precision`)."""
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import VecMonitor

    from evonav.rl.envs import training_env_seed, training_sim_config, wrap_learner_env
    from evonav.rl.flatobs import wrap_flat
    from evonav.rl.policies import get_policy_config, wrap_env_for_policy
    from evonav.rl.train import build_model, finite_action_space, get_algo_config
    from evonav.sim.config import SimConfig
    from evonav.sim.env import CrowdNavVecEnv

    acfg, pcfg = get_algo_config(algo), get_policy_config(policy)
    sim = training_sim_config(SimConfig(human_num=humans, max_human_num=humans), acfg)
    env = CrowdNavVecEnv(acfg.num_envs, sim, reward="crowdnav", seed=training_env_seed(seed))
    env, layout = wrap_flat(wrap_env_for_policy(VecMonitor(finite_action_space(env)), pcfg), flat)
    env = wrap_learner_env(env, acfg)
    model = build_model(acfg, pcfg, env, seed=seed, device=device, obs_layout=layout)
    if bf16:
        from evonav.rl.precision import set_bf16

        set_bf16(model.policy, True)
    model.set_logger(configure(None, []))
    upd = [0.0]
    train = model.train

    def timed_train() -> None:
        t = time.perf_counter()
        train()
        upd[0] += time.perf_counter() - t

    model.train = timed_train  # type: ignore[method-assign]
    model.learn(acfg.rollout_steps)  # warm-up (numba caches, allocator)
    upd[0] = 0.0
    t, c = time.perf_counter(), time.process_time()
    model.learn(steps, reset_num_timesteps=True)
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    n = int(model.num_timesteps)
    env.close()
    return {"sps": n / wall, "cpu_sps": n / cpu, "wall": wall, "cpu": cpu, "update": upd[0], "steps": n,
            "state": {k: v.clone() for k, v in model.policy.state_dict().items()}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", default="crowdnav_laptop", help="policy preset (default laptop width)")
    ap.add_argument("--algo", default="ppo_laptop", help="algo preset")
    ap.add_argument("--steps", type=int, default=16384, help="env-steps per measurement")
    ap.add_argument("--repeats", type=int, default=3, help="measurements per layout (alternating)")
    ap.add_argument("--humans", type=int, default=20, help="crowd size (= max_human_num)")
    ap.add_argument("--quick", action="store_true", help="a quarter of --steps")
    ap.add_argument("--threads", type=int, default=1, help="torch.set_num_threads (default 1)")
    ap.add_argument("--device", default="cpu", help="torch device: cpu | cuda | auto (gpu_check.sh)")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(args.threads)
    steps = args.steps // 4 if args.quick else args.steps
    from evonav.rl.model import resolve_device

    device = resolve_device(args.device)
    print(f"flat vs dict observations: policy {args.policy}, algo {args.algo}, {args.humans} humans, "
          f"{steps} env-steps x {args.repeats} per layout, seed 0, device {device}, torch threads {args.threads}, "
          f"cpus {os.cpu_count()}, load {os.getloadavg()[0]:.2f}")
    hdr = (f"{'rep':>3} {'layout':<6} {'env-steps/s':>12} {'per CPU-s':>10} {'wall s':>8} {'cpu s':>7} "
           f"{'update s':>9} {'rollout s':>10}")
    print(hdr)
    print("-" * len(hdr))
    res: dict[str, list[dict]] = {"dict": [], "flat": []}
    for rep in range(args.repeats):
        for name in ("dict", "flat"):
            r = measure(args.policy, args.algo, steps, name == "flat", humans=args.humans,
                        device=device)
            res[name].append(r)
            print(f"{rep:>3} {name:<6} {r['sps']:>12,.0f} {r['cpu_sps']:>10,.0f} {r['wall']:>8.1f} "
                  f"{r['cpu']:>7.1f} {r['update']:>9.1f} {r['wall'] - r['update']:>10.1f}", flush=True)
    med = {k: statistics.median(r["sps"] for r in v) for k, v in res.items()}
    cmed = {k: statistics.median(r["cpu_sps"] for r in v) for k, v in res.items()}
    ratios = [f["sps"] / d["sps"] for d, f in zip(res["dict"], res["flat"])]
    cratios = [f["cpu_sps"] / d["cpu_sps"] for d, f in zip(res["dict"], res["flat"])]
    upd = {k: statistics.median(r["update"] for r in v) for k, v in res.items()}
    roll = {k: statistics.median(r["wall"] - r["update"] for r in v) for k, v in res.items()}
    print(f"median env-steps/s: dict {med['dict']:,.0f}, flat {med['flat']:,.0f}: "
          f"flat / dict {med['flat'] / med['dict']:.2f}x (per repeat: "
          f"{', '.join(f'{x:.2f}' for x in ratios)}; median {statistics.median(ratios):.2f})")
    print(f"median env-steps per CPU-second (less sensitive to other processes): dict "
          f"{cmed['dict']:,.0f}, flat {cmed['flat']:,.0f}: flat / dict {cmed['flat'] / cmed['dict']:.2f}x "
          f"(per repeat: {', '.join(f'{x:.2f}' for x in cratios)}; median "
          f"{statistics.median(cratios):.2f})")
    print(f"median update s: dict {upd['dict']:.1f}, flat {upd['flat']:.1f}; median rollout s: "
          f"dict {roll['dict']:.1f}, flat {roll['flat']:.1f}")
    a, b = res["dict"][0]["state"], res["flat"][0]["state"]
    same = a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    print(f"final weights of dict and flat (repeat 0) bit-identical: {'yes' if same else 'NO'}")
    print(f"load at end {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
