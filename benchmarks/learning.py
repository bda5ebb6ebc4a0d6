"""Does a policy trained on CrowdNav++'s built-in reward navigate? SR against env-steps.

    .venv/bin/python benchmarks/learning.py                          # the issue-11 benchmark
    .venv/bin/python benchmarks/learning.py --humans 5 --steps 1000000 --seeds 0,1,2
    .venv/bin/python benchmarks/learning.py --humans 5 --steps 300000 --seeds 0 \\
        --algo ppo_laptop_v0 --tag old                               # the old recipe, for comparison
    .venv/bin/python benchmarks/learning.py --table-only             # reprint from recorded runs

Each run trains a fresh policy (``--policy``, default the laptop network ``crowdnav_laptop``)
with ``--algo`` (default the laptop recipe ``ppo_laptop``) on CrowdNav++'s reward at H humans
(``max_human_num`` 20, the pipeline's observation shape), seed s, and every ``--every`` env-steps
evaluates the current policy deterministically on the first ``--episodes`` seeds of the ``val``
manifest (:func:`evonav.rl.monitor.make_eval_callback`). A run's rows are written to
``<out>/<tag>_H<H>_s<seed>.json`` as soon as it ends; runs already recorded are not repeated
(delete the file to redo one). The table gives, per H and checkpoint, SR/CR/TR as mean ± std
over the seeds recorded.

Targets (issue 11): 5 humans SR >= 0.85 by 1M env-steps, 10 humans >= 0.70 by 2M (mean of 3
seeds); 20 humans reported at 3M. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

DEFAULT_PLAN = {5: 1_000_000, 10: 2_000_000, 20: 3_000_000}
TARGETS = {5: (1_000_000, 0.85), 10: (2_000_000, 0.70)}


def sim_config(humans: int) -> object:
    from evonav.rl.train import resolve_sim_config

    return resolve_sim_config({"setting": "random", "human_num": int(humans), "max_human_num": 20})


def run_one(algo: object, policy: object, humans: int, steps: int, seed: int, every: int,
            episodes: int, outdir: Path, verbose: bool = True, save_model: str | None = None,
            bf16: bool = False, crowd: object = None) -> dict:
    """Train one policy with periodic deterministic evaluation (always float32); return the
    record. ``bf16``: train with the attention extractor under bf16 autocast. ``crowd``: a crowd
    schedule (:mod:`evonav.rl.crowd`) for training; the evaluation stays at ``humans``."""
    import tempfile

    from evonav.rl.monitor import make_eval_callback
    from evonav.rl.policies import get_policy_config
    from evonav.rl.train import get_algo_config, train_candidate
    from evonav.sim.manifest import make_manifest

    sim = sim_config(humans)
    pcfg = get_policy_config(policy)
    acfg = get_algo_config(algo)
    seeds = make_manifest("val", episodes).seeds
    cb = make_eval_callback(seeds, sim, pcfg, every, verbose=verbose)
    with tempfile.TemporaryDirectory(prefix="evonav-learn-", dir=os.environ.get("TMPDIR")) as tmp:
        res = train_candidate("crowdnav", acfg, pcfg, sim, steps, seed, tmp, callbacks=[cb],
                              save_model=save_model is not None, log_formats=("csv",), bf16=bf16,
                              crowd=crowd)
        diag = _sb3_diag(Path(tmp) / "sb3" / "progress.csv")
        if save_model is not None and res.model_path:
            import shutil

            shutil.copy2(res.model_path, save_model)
    return {"humans": humans, "seed": seed, "steps": steps, "every": every,
            "episodes": episodes, "algo": acfg.to_dict(), "policy": pcfg.to_dict(),
            "wall_s": res.wall_s, "cpu_s": res.cpu_s, "env_steps": res.env_steps,
            "crowd": res.extra.get("crowd"), "rows": cb.rows, "sb3": diag,
            "train_curve": res.curve, "precision": res.extra.get("precision", "fp32")}


def _sb3_diag(path: Path) -> list[dict]:
    """Every 10th row of SB3's progress.csv (explained variance, entropy, losses, KL)."""
    import pandas as pd

    if not path.is_file():
        return []
    df = pd.read_csv(path)
    keep = [c for c in ("time/total_timesteps", "train/explained_variance", "train/entropy_loss",
                        "train/value_loss", "train/policy_gradient_loss", "train/approx_kl",
                        "train/clip_fraction", "train/std", "train/n_updates") if c in df.columns]
    df = df[keep].iloc[::10]
    return json.loads(df.to_json(orient="records"))


def table(records: list[dict]) -> str:
    """Mean ± std over seeds per (H, checkpoint)."""
    out = []
    by_h: dict[int, list[dict]] = {}
    for r in records:
        by_h.setdefault(int(r["humans"]), []).append(r)
    for h in sorted(by_h):
        recs = by_h[h]
        every = recs[0]["every"]
        out.append(f"\nH = {h} humans, {len(recs)} seed(s) {sorted(r['seed'] for r in recs)}, "
                   f"deterministic eval on {recs[0]['episodes']} val scenarios")
        hdr = (f"{'env-steps':>10} {'n':>2} {'SR':>13} {'CR':>13} {'TR':>13} {'speed m/s':>10} "
               f"{'train SR':>9}")
        out.append(hdr)
        out.append("-" * len(hdr))
        grid = sorted({int(round(row["env_steps"] / every)) * every
                       for r in recs for row in r["rows"]})
        for g in grid:
            rows = []
            for r in recs:
                near = [row for row in r["rows"] if abs(row["env_steps"] - g) < every / 2]
                if near:
                    rows.append(near[0])
            if not rows:
                continue

            def ms(k: str) -> str:
                v = np.array([row[k] for row in rows], float)
                return f"{v.mean():.2f} ± {v.std(ddof=1):.2f}" if len(v) > 1 else f"{v.mean():.2f}"
            out.append(f"{g:>10,} {len(rows):>2} {ms('SR'):>13} {ms('CR'):>13} {ms('TR'):>13} "
                       f"{np.mean([r['mean_speed'] for r in rows]):>10.2f} "
                       f"{np.mean([r['train_SR'] for r in rows]):>9.2f}")
        if h in TARGETS:
            at, tgt = TARGETS[h]
            done = [r for r in recs if not r.get("partial")]
            best = [max((row["SR"] for row in r["rows"] if row["env_steps"] <= at * 1.02),
                        default=float("nan")) for r in done]
            last = [[row for row in r["rows"] if row["env_steps"] <= at * 1.02] for r in done]
            final = [l[-1]["SR"] for l in last if l]
            short = [f"seed {r['seed']} unfinished at {r['rows'][-1]['env_steps']:,.0f}"
                     for r in recs if r.get("partial")]
            out.append(f"target: SR >= {tgt} by {at:,} env-steps; finished seeds "
                       f"{[r['seed'] for r in done]}: SR at the last checkpoint <= {at:,} "
                       f"{np.mean(final) if final else float('nan'):.2f} (per seed "
                       f"{[round(x, 2) for x in final]}), best per seed "
                       f"{[round(x, 2) for x in best]}{'; not counted: ' + ', '.join(short) if short else ''}")
        walls = [r["wall_s"] for r in recs if not r.get("partial")]
        if walls:
            out.append(f"training wall time per finished run: {np.mean(walls):.0f} s (excluding "
                       f"evaluation; shared, loaded 2-core machine)")
    return "\n".join(out)


def zero_shot(outdir: Path, tag: str, trained_h: int, human_nums: list[int], episodes: int) -> str:
    """Evaluate the saved final models ``<tag>_H<trained_h>_s*.zip`` at other crowd sizes on the
    same ``val`` scenarios (not the benchmark's protocol, which trains at each H)."""
    from evonav.rl.evaluate import evaluate_model, load_policy
    from evonav.sim.manifest import make_manifest

    lines = [f"trained at H={trained_h}, evaluated at H={human_nums} on {episodes} val scenarios"]
    for z in sorted(outdir.glob(f"{tag}_H{trained_h}_s*.zip")):
        pol = load_policy(z, "crowdnav_laptop")
        _, s = evaluate_model(pol, make_manifest("val", episodes).seeds, sim_config(trained_h),
                              human_nums=human_nums)
        for _, r in s.iterrows():
            lines.append(f"{z.stem}  H={int(r['H']):>2}  SR {r['SR']:.2f}  CR {r['CR']:.2f}  "
                         f"TR {r['TR']:.2f}  NT {r['NT']:.1f} s")
    return "\n".join(lines)


def load_records(outdir: Path, tag: str) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted(outdir.glob(f"{tag}_H*_s*.json"))]


def records_from_log(path: Path, tag: str, every: int, episodes: int) -> list[dict]:
    """Rebuild run records (rows only) from a run's printed progress lines, for runs that were
    stopped before they wrote their JSON. Marked ``"partial": True``."""
    recs: list[dict] = []
    cur = None
    for line in Path(path).read_text().splitlines():
        if line.startswith(f"== {tag}: "):
            kv = dict(x.split("=") for x in line.split(": ", 1)[1].split() if "=" in x)
            cur = {"humans": int(kv["H"]), "seed": int(kv["seed"]), "every": every,
                   "episodes": episodes, "rows": [], "wall_s": float("nan"), "partial": True,
                   "policy": {"name": "?"}, "algo": "?"}
            recs.append(cur)
        elif cur is not None and line.startswith("env_steps="):
            row = {k: float(v) for k, v in (x.split("=") for x in line.split())}
            cur["rows"].append(row)
    return [r for r in recs if r["rows"]]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--humans", default="5,10,20", help="comma list of crowd sizes")
    ap.add_argument("--steps", type=int, default=0,
                    help="env-steps per run (0: 1M at 5, 2M at 10, 3M at 20 humans)")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--algo", default="ppo_laptop", help="algo preset name or JSON dict")
    ap.add_argument("--policy", default="crowdnav_laptop", help="policy preset name or JSON dict")
    ap.add_argument("--every", type=int, default=100_000, help="env-steps between evaluations")
    ap.add_argument("--episodes", type=int, default=50, help="val scenarios per evaluation")
    ap.add_argument("--out", default="out/benchmarks/learning")
    ap.add_argument("--tag", default="laptop", help="file prefix of this configuration's runs")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--table-only", action="store_true")
    ap.add_argument("--zero-shot", default=None,
                    help="e.g. 5:5,10,20 -- evaluate the saved H=5 models at 5, 10, 20 humans and exit")
    ap.add_argument("--from-log", default=None,
                    help="with --table-only: also take runs without a JSON from this progress log")
    ap.add_argument("--quiet", action="store_true")
    ap.add_argument("--bf16", action="store_true",
                    help="train with bf16 autocast of the extractor (use another --tag; "
                         "benchmarks/bf16.py --learning runs fp32 and bf16 side by side)")
    ap.add_argument("--save-models", action="store_true",
                    help="keep each run's final model as <out>/<tag>_H<H>_s<seed>.zip")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(args.threads)
    outdir = Path(args.out)
    outdir.mkdir(parents=True, exist_ok=True)
    algo = json.loads(args.algo) if args.algo.startswith("{") else args.algo
    policy = json.loads(args.policy) if args.policy.startswith("{") else args.policy
    if args.zero_shot:
        th_, hs = args.zero_shot.split(":")
        print(zero_shot(outdir, args.tag, int(th_), [int(x) for x in hs.split(",")], args.episodes))
        return 0
    if not args.table_only:
        for h in [int(x) for x in args.humans.split(",")]:
            for s in [int(x) for x in args.seeds.split(",")]:
                path = outdir / f"{args.tag}_H{h}_s{s}.json"
                if path.exists():
                    continue
                steps = args.steps or DEFAULT_PLAN.get(h, 1_000_000)
                print(f"== {args.tag}: H={h} seed={s} steps={steps:,}", flush=True)
                t = time.perf_counter()
                rec = run_one(algo, policy, h, steps, s, args.every, args.episodes, outdir,
                              verbose=not args.quiet,
                              save_model=str(path.with_suffix(".zip")) if args.save_models else None,
                              bf16=args.bf16)
                rec["total_wall_s"] = round(time.perf_counter() - t, 1)
                tmp = path.with_suffix(".tmp")
                tmp.write_text(json.dumps(rec))
                os.replace(tmp, path)
    recs = load_records(outdir, args.tag)
    if args.from_log:
        have = {(int(r["humans"]), int(r["seed"])) for r in recs}
        extra = [r for r in records_from_log(Path(args.from_log), args.tag, args.every, args.episodes)
                 if (r["humans"], r["seed"]) not in have]
        for r in extra:
            print(f"(H={r['humans']} seed {r['seed']}: unfinished run (no JSON), rows from its "
                  f"progress log up to {r['rows'][-1]['env_steps']:,.0f} env-steps)")
        recs += extra
    if not recs:
        print("no recorded runs", file=sys.stderr)
        return 1
    print(f"[{args.tag}] algo {recs[0]['algo']}\npolicy {recs[0]['policy']['name']}")
    print(table(recs))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
