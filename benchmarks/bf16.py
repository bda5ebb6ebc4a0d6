"""bf16 autocast of the attention extractor (the ``bf16`` param, evonav.rl.precision) against
float32: training throughput at laptop and paper width in the same run, the extractor alone, and
a side-by-side learning comparison.

    .venv/bin/python benchmarks/bf16.py                    # throughput, both widths, 3 repeats
    .venv/bin/python benchmarks/bf16.py --quick            # a quarter of the steps (~3 min idle)
    .venv/bin/python benchmarks/bf16.py --extractor-only   # extractor forward + backward (~20 s)
    .venv/bin/python benchmarks/bf16.py --learning --width laptop --steps 300000 --seeds 0,1
    .venv/bin/python benchmarks/bf16.py --learning --precisions bf16 ...  # one precision per process
    .venv/bin/python benchmarks/bf16.py --learning --table-only

Throughput: every measurement builds a fresh model on ``CrowdNavVecEnv`` (20 humans, CrowdNav++
reward) with the training's own wrappers, runs one warm-up rollout, then times
``model.learn(steps)`` (``benchmarks/flat_obs.py``'s ``measure``): env-steps per wall second, per
CPU-second of the process (moves less with other processes' load), and the PPO update's share.
Rows: laptop width (``crowdnav_laptop`` + ``ppo_laptop``) and paper width (``crowdnav_paper_ff``
+ ``ppo_paper``), fp32 and bf16 alternating within each repeat (fp32, bf16, fp32, bf16, ...) so
machine load hits both alike; ratios are bf16 / fp32 per repeat and of the medians. One torch
thread unless ``--threads``.

Learning (``--learning``): for each seed, a float32 and a bf16 training of the same network,
recipe, seed and crowd (``benchmarks/learning.py``'s ``run_one``: deterministic float32
evaluation on the first ``--episodes`` ``val`` scenarios every ``--every`` env-steps), run in the
order fp32 s0, bf16 s0, fp32 s1, ... Records go to ``<out>/{fp32,bf16}_<width>_<algo>_H<H>_s<seed>.json``
as each run ends (finished runs are not repeated), and the table puts SR / CR (mean ± std over
the seeds finished in both) side by side per checkpoint. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

#: width -> (policy preset, algo preset, throughput env-steps per measurement)
WIDTHS = {"laptop": ("crowdnav_laptop", "ppo_laptop", 16384),
          "paper": ("crowdnav_paper_ff", "ppo_paper", 1920)}
#: the learning comparison trains both widths with the laptop recipe (ppo_paper's lr 4e-5 needs
#: ~1e7 env-steps, beyond this machine)
LEARN_ALGO = "ppo_laptop"


def throughput(widths: list[str], quick: bool, repeats: int, device: str) -> None:
    from flat_obs import measure  # benchmarks/flat_obs.py

    print(f"{'width':<7} {'rep':>3} {'prec':<5} {'env-steps/s':>12} {'per CPU-s':>10} {'wall s':>7} "
          f"{'cpu s':>7} {'update s':>9} {'rollout s':>10}")
    print("-" * 78)
    summary = []
    for w in widths:
        pol, algo, steps = WIDTHS[w]
        steps = steps // 4 if quick else steps
        res: dict[str, list[dict]] = {"fp32": [], "bf16": []}
        for rep in range(repeats):
            for prec in ("fp32", "bf16"):
                r = measure(pol, algo, steps, False, device=device, bf16=prec == "bf16")
                r.pop("state")
                res[prec].append(r)
                print(f"{w:<7} {rep:>3} {prec:<5} {r['sps']:>12,.0f} {r['cpu_sps']:>10,.0f} "
                      f"{r['wall']:>7.1f} {r['cpu']:>7.1f} {r['update']:>9.1f} "
                      f"{r['wall'] - r['update']:>10.1f}", flush=True)
        summary.append((w, pol, algo, steps, res))
    print()
    for w, pol, algo, steps, res in summary:
        def med(p: str, k: str) -> float:
            return statistics.median(r[k] for r in res[p])

        wr = [b["sps"] / f["sps"] for f, b in zip(res["fp32"], res["bf16"])]
        cr = [b["cpu_sps"] / f["cpu_sps"] for f, b in zip(res["fp32"], res["bf16"])]
        upd = {p: statistics.median(r["update"] for r in res[p]) for p in res}
        roll = {p: statistics.median(r["wall"] - r["update"] for r in res[p]) for p in res}
        print(f"{w} width ({pol}, {algo}, {steps} env-steps x {len(wr)}): median env-steps/s fp32 "
              f"{med('fp32', 'sps'):,.0f}, bf16 {med('bf16', 'sps'):,.0f}: bf16 / fp32 "
              f"{med('bf16', 'sps') / med('fp32', 'sps'):.2f}x wall (per repeat "
              f"{', '.join(f'{x:.2f}' for x in wr)}), {med('bf16', 'cpu_sps') / med('fp32', 'cpu_sps'):.2f}x "
              f"per CPU-second (per repeat {', '.join(f'{x:.2f}' for x in cr)}); update s fp32 "
              f"{upd['fp32']:.1f} / bf16 {upd['bf16']:.1f} ({upd['fp32'] / max(upd['bf16'], 1e-9):.2f}x), "
              f"rollout s {roll['fp32']:.1f} / {roll['bf16']:.1f}")


def extractor_only(device: str = "cpu", reps: int = 10) -> None:
    """Forward + backward of the extractor alone, fp32 vs bf16 autocast, same weights and batch:
    the update's minibatch (256 rows) and the rollout's batch (16 rows, forward only, no grad),
    20 human rows each detected with probability 0.3. CPU time per call on the CPU (one thread,
    robust to other processes), wall time with CUDA synchronisation on a GPU."""
    import torch as th

    from gymnasium import spaces

    from evonav.rl.policies import LAPTOP_WIDTHS, PAPER_WIDTHS, CrowdAttnExtractor

    def box(*shape: int) -> spaces.Box:
        return spaces.Box(-np.inf, np.inf, shape, np.float32)

    space = spaces.Dict({"robot_node": box(7), "temporal_edges": box(2), "robot_history": box(36),
                         "spatial_edges": box(20, 12), "visible_masks": box(20),
                         "detected_human_num": box(1)})  # the laptop / paper_ff observation

    def batch(n: int) -> dict:
        g = th.Generator().manual_seed(0)
        m = th.sort((th.rand(n, 20, generator=g) < 0.3).float(), 1, descending=True).values
        e = th.where(m[..., None] > 0, th.randn(n, 20, 12, generator=g) * 3, th.tensor(15.0))
        d = {"robot_node": th.randn(n, 7, generator=g), "temporal_edges": th.randn(n, 2, generator=g),
             "robot_history": th.randn(n, 36, generator=g), "spatial_edges": e,
             "visible_masks": m, "detected_human_num": m.sum(1, keepdim=True)}
        return {k: v.to(device) for k, v in d.items()}

    cuda = device.startswith("cuda")

    def clock() -> float:
        if cuda:
            th.cuda.synchronize()
            return time.perf_counter()
        return time.process_time()  # CPU time: one thread, robust to other processes

    print(f"\nextractor alone (fast path) on {device}, 30 % of 20 rows detected, "
          f"{'wall' if cuda else 'CPU'} ms per call")
    print(f"{'width':<7} {'call':<22} {'fp32 ms':>8} {'bf16 ms':>8} {'fp32/bf16':>10}")
    for name, w in (("laptop", LAPTOP_WIDTHS), ("paper", PAPER_WIDTHS)):
        th.manual_seed(0)
        ex = CrowdAttnExtractor(space, w).to(device)
        for label, n, grad in (("update fwd+bwd, 256", 256, True), ("rollout fwd, 16", 16, False)):
            obs = batch(n)
            ms = {}
            for prec in ("fp32", "bf16", "fp32", "bf16"):  # alternating; the second pair counts
                ex.autocast_dtype = th.bfloat16 if prec == "bf16" else None

                def call() -> None:
                    if grad:
                        ex(obs).sum().backward()
                    else:
                        with th.no_grad():
                            ex(obs)
                for _ in range(3):
                    call()
                k = max(2, reps // 2) if name == "paper" and grad else reps * 5
                t = clock()
                for _ in range(k):
                    call()
                ms[prec] = (clock() - t) / k * 1e3
            print(f"{name:<7} {label:<22} {ms['fp32']:>8.2f} {ms['bf16']:>8.2f} "
                  f"{ms['fp32'] / ms['bf16']:>9.2f}x", flush=True)
        ex.autocast_dtype = None


def learning(args: argparse.Namespace) -> None:
    from learning import run_one  # benchmarks/learning.py

    pol = WIDTHS[args.width][0]
    outdir = Path(args.out)
    outdir.mkdir(parents=True, exist_ok=True)
    seeds = [int(x) for x in args.seeds.split(",")]
    if not args.table_only:
        for s in seeds:
            for prec in [x.strip() for x in args.precisions.split(",")]:
                path = outdir / f"{prec}_{args.width}_{args.algo}_H{args.humans}_s{s}.json"
                if path.exists():
                    continue
                print(f"== {prec} {args.width} H={args.humans} seed={s} steps={args.steps:,}",
                      flush=True)
                t = time.perf_counter()
                rec = run_one(args.algo, pol, args.humans, args.steps, s, args.every, args.episodes,
                              outdir, verbose=not args.quiet, bf16=prec == "bf16")
                rec["total_wall_s"] = round(time.perf_counter() - t, 1)
                tmp = path.with_suffix(".tmp")
                tmp.write_text(json.dumps(rec))
                os.replace(tmp, path)
    print(side_by_side(outdir, args.width, args.algo, args.humans))


def side_by_side(outdir: Path, width: str, algo: str, humans: int) -> str:
    recs: dict[str, dict[int, dict]] = {"fp32": {}, "bf16": {}}
    for prec in recs:
        for p in sorted(outdir.glob(f"{prec}_{width}_{algo}_H{humans}_s*.json")):
            r = json.loads(p.read_text())
            recs[prec][int(r["seed"])] = r
    both = sorted(set(recs["fp32"]) & set(recs["bf16"]))
    if not both:
        return f"no seed with both fp32 and bf16 runs in {outdir} ({width}, H={humans})"
    r0 = recs["fp32"][both[0]]
    every = r0["every"]
    out = [f"{width} width ({r0['policy']['name']}, {algo}), H={humans}, seeds {both}, "
           f"deterministic float32 eval on {r0['episodes']} val scenarios; mean ± std over seeds",
           f"{'env-steps':>10} {'SR fp32':>13} {'SR bf16':>13} {'CR fp32':>13} {'CR bf16':>13} "
           f"{'trainSR fp32':>13} {'trainSR bf16':>13}"]
    out.append("-" * len(out[-1]))

    def at(prec: str, g: float, k: str) -> list[float]:
        v = []
        for s in both:
            near = [row for row in recs[prec][s]["rows"] if abs(row["env_steps"] - g) < every / 2]
            if near:
                v.append(float(near[0][k]))
        return v

    def ms(v: list[float]) -> str:
        if not v:
            return "-"
        return f"{np.mean(v):.2f} ± {np.std(v, ddof=1):.2f}" if len(v) > 1 else f"{v[0]:.2f}"

    grid = sorted({int(round(row["env_steps"] / every)) * every for p in recs for s in both
                   for row in recs[p][s]["rows"]})
    for g in grid:
        out.append(f"{g:>10,} {ms(at('fp32', g, 'SR')):>13} {ms(at('bf16', g, 'SR')):>13} "
                   f"{ms(at('fp32', g, 'CR')):>13} {ms(at('bf16', g, 'CR')):>13} "
                   f"{ms(at('fp32', g, 'train_SR')):>13} {ms(at('bf16', g, 'train_SR')):>13}")
    for prec in ("fp32", "bf16"):
        w = [recs[prec][s]["wall_s"] for s in both]
        sp = [recs[prec][s]["env_steps"] / recs[prec][s]["wall_s"] for s in both]
        out.append(f"{prec}: training wall {np.mean(w):.0f} s per run (excluding evaluation), "
                   f"{np.mean(sp):,.0f} env-steps/s")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--widths", default="laptop,paper", help="throughput rows: laptop,paper")
    ap.add_argument("--quick", action="store_true", help="a quarter of the throughput steps")
    ap.add_argument("--repeats", type=int, default=3, help="throughput measurements per precision")
    ap.add_argument("--extractor", action="store_true", help="also time the extractor alone")
    ap.add_argument("--extractor-only", action="store_true", help="only the extractor timing")
    ap.add_argument("--threads", type=int, default=1, help="torch.set_num_threads (default 1)")
    ap.add_argument("--device", default="cpu", help="torch device: cpu | cuda | auto")
    ap.add_argument("--learning", action="store_true", help="the side-by-side learning comparison")
    ap.add_argument("--width", default="laptop", choices=sorted(WIDTHS), help="--learning network")
    ap.add_argument("--algo", default=LEARN_ALGO, help="--learning algo preset name")
    ap.add_argument("--humans", type=int, default=5, help="--learning crowd size")
    ap.add_argument("--steps", type=int, default=300_000, help="--learning env-steps per run")
    ap.add_argument("--seeds", default="0,1", help="--learning seeds")
    ap.add_argument("--every", type=int, default=50_000, help="--learning env-steps between evaluations")
    ap.add_argument("--episodes", type=int, default=50, help="--learning val scenarios per evaluation")
    ap.add_argument("--out", default="out/benchmarks/bf16_learning")
    ap.add_argument("--precisions", default="fp32,bf16",
                    help="--learning: which to train (e.g. 'bf16' in a second process, one per core)")
    ap.add_argument("--table-only", action="store_true", help="--learning: reprint from records")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    import torch

    from evonav.rl.model import resolve_device

    torch.set_num_threads(args.threads)
    device = resolve_device(args.device)
    print(f"bf16 vs fp32: device {device}, torch {torch.__version__}, threads {args.threads}, cpus "
          f"{os.cpu_count()}, load {os.getloadavg()[0]:.2f}")
    if args.learning:
        bad = set(x.strip() for x in args.precisions.split(",")) - {"fp32", "bf16"}
        if bad:
            print(f"unknown precisions {sorted(bad)}; choose from fp32, bf16", file=sys.stderr)
            return 2
        learning(args)
    elif args.extractor_only:
        extractor_only(device)
    else:
        widths = [w.strip() for w in args.widths.split(",")]
        bad = [w for w in widths if w not in WIDTHS]
        if bad:
            print(f"unknown widths {bad}; choose from {sorted(WIDTHS)}", file=sys.stderr)
            return 2
        throughput(widths, args.quick, args.repeats, device)
        if args.extractor:
            extractor_only(device)
    print(f"load at end {os.getloadavg()[0]:.2f} (shared machine: compare within one run)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
