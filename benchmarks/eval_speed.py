"""Held-out evaluation speed of a trained policy: the old evaluation path against the new one,
same run, same model, same seeds (the final-evaluation protocol's ``test`` manifest).

    .venv/bin/python benchmarks/eval_speed.py                      # 100 episodes, H = 5 and 20
    .venv/bin/python benchmarks/eval_speed.py --episodes 30 --hs 5,10,15,20
    .venv/bin/python benchmarks/eval_speed.py --model runs/.../model.zip --policy crowdnav_laptop

Paths (rows):

* ``old``: what ``evaluate_model`` did before: SB3 ``predict`` on every env slot, 16 slots, torch
  with its default thread count (the stage process never set it: 2 threads on this machine);
* ``old-1t``: the same with one torch thread (separates the thread effect from the rest);
* ``new``: the default path now: one torch thread, the direct no-grad mean-action forward on the
  active slots only, all episodes in one batch (``eval.batch_size`` = 128), and the test phase's
  ground-truth futures advanced by one ORCA step per step where that is exact
  (``World.advance_truth``) instead of K steps recomputed;
* ``new-recompute``: ``new`` with the futures recomputed every step (``old`` does that too):
  separates the simulator's share from the policy side's.

A last block times the protocol's own call, every H of ``--all-hs`` in one ``evaluate_model``
call (the new path plays them in lock step: one forward per step for all H), for the paths of
``--all-paths``.

Every path's per-episode table is compared with the ``old-1t`` one (``identical`` column: exact
equality of every column; ``same_outcomes``, ``max_abs_diff`` over the float columns). With
fewer than 16 episodes the old path's batches have fewer than 16 rows, where torch's CPU GEMM
gives slightly different floats (``docs/fidelity.md``, "Evaluation numerics"), so its table is
not the >= 16-row one the new path gives. Times are wall seconds of ``evaluate_model`` after a warm-up (numba
kernels compiled, model loaded); ms/step = wall / env-steps evaluated. Nothing is asserted.
The default model is the committed ``tests/fixtures/trained_laptop_H5.zip`` (laptop network,
CrowdNav++ reward, 5 training humans, 1M env-steps).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", default=str(ROOT / "tests" / "fixtures" / "trained_laptop_H5.zip"))
    ap.add_argument("--policy", default="crowdnav_laptop")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--hs", default="5,20", help="human counts, comma separated")
    ap.add_argument("--setting", default="random")
    ap.add_argument("--train-human-num", type=int, default=5,
                    help="SimConfig.human_num of the base config (H is overridden per row)")
    ap.add_argument("--paths", default="old,old-1t,new-recompute,new")
    ap.add_argument("--all-hs", default="5,10,15,20", help="H of the all-H block ('' = skip)")
    ap.add_argument("--all-paths", default="old-1t,new")
    args = ap.parse_args()

    import torch

    from evonav.rl.evaluate import DEFAULT_BATCH_SIZE, SB3RobotPolicy, evaluate_model, load_policy
    from evonav.rl.train import resolve_sim_config
    from evonav.sim.manifest import make_manifest
    from evonav.sim.world import World

    hs = [int(h) for h in args.hs.split(",")]
    sim = resolve_sim_config({"setting": args.setting, "human_num": args.train_human_num,
                              "max_human_num": 20})
    seeds = make_manifest("test", args.episodes)
    model = load_policy(args.model, args.policy).model
    default_threads = torch.get_num_threads()
    paths = {
        "old": dict(direct=False, batch_size=16, torch_threads=None, advance=False),
        "old-1t": dict(direct=False, batch_size=16, torch_threads=1, advance=False),
        "new-recompute": dict(direct=True, batch_size=DEFAULT_BATCH_SIZE, torch_threads=1,
                              advance=False),
        "new": dict(direct=True, batch_size=DEFAULT_BATCH_SIZE, torch_threads=1, advance=True),
    }
    chosen = [p for p in args.paths.split(",")]
    # warm-up: numba kernels and torch at both H
    evaluate_model(SB3RobotPolicy(model, args.policy), make_manifest("val", 16), sim,
                   human_nums=hs, torch_threads=1)
    all_hs = [int(h) for h in args.all_hs.split(",") if h]
    jobs = [([h], name) for h in hs for name in chosen]
    if all_hs:
        jobs += [(all_hs, name) for name in args.all_paths.split(",")]
    rows, tables = [], {}
    for h_list, name in jobs:
        h = "all" if len(h_list) > 1 else h_list[0]
        cfg = paths[name]
        pol = SB3RobotPolicy(model, args.policy, name="trained", direct=cfg["direct"])
        World.advance_truth = cfg["advance"]
        t = time.perf_counter()
        ep, _ = evaluate_model(pol, seeds, sim, human_nums=h_list, batch_size=cfg["batch_size"],
                               torch_threads=cfg["torch_threads"])
        wall = time.perf_counter() - t
        World.advance_truth = True
        tables[(name, h)] = ep
        steps = int(ep["steps"].sum())
        rows.append({"H": h, "path": name,
                     "threads": cfg["torch_threads"] or default_threads,
                     "batch": cfg["batch_size"], "direct": cfg["direct"],
                     "advance": cfg["advance"],
                     "episodes": len(ep), "env_steps": steps, "wall_s": round(wall, 2),
                     "ms_per_step": round(1000 * wall / steps, 3)})
        print(f"  H={h} {name}: {wall:.2f} s", flush=True)
    df = pd.DataFrame(rows)
    df["H"] = df["H"].astype(str)
    tables = {(n, str(h)): t for (n, h), t in tables.items()}
    paths_at = df.groupby("H")["path"].apply(set).to_dict()

    def base(h: str) -> str:
        return "old-1t" if "old-1t" in paths_at[h] else sorted(paths_at[h])[0]

    def diff(a: pd.DataFrame, b: pd.DataFrame) -> tuple[bool, bool, float]:
        num = [c for c in a.columns if pd.api.types.is_float_dtype(a[c])]
        d = (a[num] - b[num]).abs().to_numpy()
        return (a.equals(b), bool((a["outcome"] == b["outcome"]).all()),
                float(np.nanmax(d)) if d.size else 0.0)

    cmp = [diff(tables[(r.path, r.H)], tables[(base(r.H), r.H)]) for r in df.itertuples()]
    df["identical"] = [c[0] for c in cmp]
    df["same_outcomes"] = [c[1] for c in cmp]
    df["max_abs_diff"] = [c[2] for c in cmp]
    ms = df.set_index(["H", "path"])["ms_per_step"]
    for ref in ("old", "old-1t"):
        if ref in chosen:
            df[f"x_vs_{ref}"] = [round(ms[(r.H, ref)] / r.ms_per_step, 2)
                                 if (r.H, ref) in ms.index else float("nan")
                                 for r in df.itertuples()]
    print(f"\nevaluation speed: model {Path(args.model).name}, {args.episodes} test episodes per "
          f"H, torch default threads = {default_threads}")
    print(df.to_string(index=False))


if __name__ == "__main__":
    main()
