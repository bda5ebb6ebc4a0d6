"""Which training recipe learns 20-human crowds? SR at 20 humans against env-steps and CPU-seconds.

    .venv/bin/python benchmarks/crowd_recipe.py --rows shape_128x16,curr_5_10_20 --seeds 0
    .venv/bin/python benchmarks/crowd_recipe.py --rows all --seeds 0,1,2 --steps 3000000
    .venv/bin/python benchmarks/crowd_recipe.py --table-only          # reprint from recorded runs

Every row trains the laptop network (``crowdnav_laptop``) on CrowdNav++'s reward, random
setting, from scratch, and every ``--every`` env-steps evaluates it deterministically at **20
humans** on the first ``--episodes`` seeds of the ``val`` manifest
(:func:`evonav.rl.monitor.make_eval_callback`). Rows differ from ``base`` (today's ``ppo_laptop``:
16 envs x 64 steps, 4 epochs of batch 256, lr 3e-4, reward scaling, timeouts bootstrapped, all
envs at 20 humans) in one group of settings each:

* rollout shape: envs per process x steps per env, at equal batch (1024) and at larger batch;
* crowd: a curriculum over crowd size (5 -> 10 -> 20) and mixed sizes in one vectorised env
  (:mod:`evonav.rl.crowd`), against 20 from scratch;
* update: epochs, minibatch size, a linear learning-rate anneal (SB3 schedule), a KL target.

A run's record (``<out>/<row>_s<seed>.json``: checkpoints with SR/CR/TR, CPU-seconds of training
excluding evaluation, SB3's approx-KL / clip fraction / std every 10th update) is written when it
ends; recorded runs are not repeated. The table gives, per row, mean ± std over the recorded
seeds of SR at the last checkpoint and at fixed env-step marks, and env-steps per CPU-second.
Nothing is asserted; the default recipe is chosen from this table (``docs/fidelity.md``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from learning import run_one  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
EVAL_HUMANS = 20

#: row -> (algo overrides of ppo_laptop, crowd schedule spec or None, what it tests)
ROWS: dict[str, tuple[dict[str, Any], str | None, str]] = {
    "base": ({}, None, "ppo_laptop: 16x64, 4 epochs x 4 minibatches (256), all at 20"),
    "shape_64x16": ({"num_envs": 64, "n_steps": 16}, None, "64 envs x 16 steps (batch 1024)"),
    "shape_128x16": ({"num_envs": 128, "n_steps": 16, "n_minibatches": 8}, None,
                     "128 x 16 (batch 2048, minibatch 256)"),
    "shape_256x8": ({"num_envs": 256, "n_steps": 8, "n_minibatches": 8}, None,
                    "256 x 8 (batch 2048, minibatch 256)"),
    "shape_128x16_mb512": ({"num_envs": 128, "n_steps": 16, "n_minibatches": 4}, None,
                           "128 x 16, minibatch 512"),
    "shape_128x16_e2": ({"num_envs": 128, "n_steps": 16, "n_minibatches": 4, "n_epochs": 2}, None,
                        "128 x 16, 2 epochs of minibatch 512"),
    "curr_5_10_20": ({"num_envs": 128, "n_steps": 16, "n_minibatches": 8},
                     "0:5;600000:10;1200000:20", "128 x 16, curriculum 5 -> 10 (600k) -> 20 (1.2M)"),
    "curr_e2": ({"num_envs": 128, "n_steps": 16, "n_minibatches": 4, "n_epochs": 2},
                "0:5;600000:10;1200000:20", "curriculum 5 -> 10 -> 20, 2 epochs of minibatch 512"),
    "mix_5_10_20": ({"num_envs": 128, "n_steps": 16, "n_minibatches": 8}, "0:5=0.25,10=0.25,20=0.5",
                    "128 x 16, mixed crowds: 25 % at 5, 25 % at 10, 50 % at 20"),
    "curr_mix": ({"num_envs": 128, "n_steps": 16, "n_minibatches": 8},
                 "0:5=0.5,10=0.5;600000:5=0.2,10=0.3,20=0.5;1200000:10=0.25,20=0.75",
                 "128 x 16, mixed crowds shifting towards 20"),
    "shape_128x16_kl": ({"num_envs": 128, "n_steps": 16, "n_minibatches": 8, "target_kl": 0.02},
                        None, "128 x 16, KL target 0.02"),
    "shape_128x16_lr": ({"num_envs": 128, "n_steps": 16, "n_minibatches": 8, "lr_anneal": True},
                        None, "128 x 16, lr 3e-4 annealed linearly to 0"),
    "curr_e1": ({"num_envs": 128, "n_steps": 16, "n_minibatches": 8, "n_epochs": 1},
                "0:5;600000:10;1200000:20", "curriculum 5 -> 10 -> 20, 1 epoch of minibatch 256"),
    "curr_mix_lin": ({"num_envs": 128, "n_steps": 16, "n_minibatches": 8, "lr_anneal": True},
                     "0:5=0.5,10=0.5;600000:5=0.2,10=0.3,20=0.5;1200000:10=0.25,20=0.75",
                     "mixed crowds shifting towards 20, lr 3e-4 annealed linearly to 0"),
    "curr_mix_e2": ({"num_envs": 128, "n_steps": 16, "n_minibatches": 4, "n_epochs": 2},
                    "0:5=0.5,10=0.5;600000:5=0.2,10=0.3,20=0.5;1200000:10=0.25,20=0.75",
                    "mixed crowds shifting towards 20, 2 epochs of minibatch 512"),
    "curr_e2_lin": ({"num_envs": 128, "n_steps": 16, "n_minibatches": 4, "n_epochs": 2,
                     "lr_anneal": True}, "0:5;600000:10;1200000:20",
                    "curriculum 5 -> 10 -> 20, 2 epochs of minibatch 512, lr annealed linearly to 0"),
    "curr_e1_lin": ({"num_envs": 128, "n_steps": 16, "n_minibatches": 8, "n_epochs": 1,
                     "lr_anneal": True}, "0:5;600000:10;1200000:20",
                    "curriculum 5 -> 10 -> 20, 1 epoch of minibatch 256, lr annealed linearly to 0"),
    "dsrnn_e1": ({"num_envs": 128, "n_steps": 16, "n_minibatches": 8, "n_epochs": 1},
                 "0:5;600000:10;1200000:20", "DS-RNN (dsrnn_laptop) on curr_e1's recipe"),
    "dsrnn_e2": ({"num_envs": 128, "n_steps": 16, "n_minibatches": 4, "n_epochs": 2},
                 "0:5;600000:10;1200000:20", "DS-RNN (dsrnn_laptop) on curr_e2's recipe"),
    "curr_e1_w64": ({"num_envs": 128, "n_steps": 16, "n_minibatches": 8, "n_epochs": 1},
                    "0:5;600000:10;1200000:20",
                    "curriculum 5 -> 10 -> 20, 1 epoch of minibatch 256, network width 64"),
    "w64_k2m": ({"num_envs": 128, "n_steps": 16, "n_minibatches": 8, "n_epochs": 1},
                "0:5;20%:10;40%:20",
                "curr_e1_w64 trained for 2M env-steps (run with --steps 2000000): phases at 20 % / 40 %"),
}

#: rows trained with another network than ``crowdnav_laptop``: a policy preset name, or fields
#: of ``crowdnav_laptop`` overridden
POLICIES: dict[str, str | dict[str, Any]] = {
    "w64_k2m": "crowdnav_laptop_w64",
    "dsrnn_e1": "dsrnn_laptop",
    "dsrnn_e2": "dsrnn_laptop",
    "curr_e1_w64": {"name": "crowdnav_laptop_w64",
                    "widths": {"robot_dim": 64, "hh_hidden": 64, "attn_dim": 64, "n_heads": 2,
                               "spatial_dim": 64, "rh_dim": 32, "core_in": 64,
                               "goal_relative": True}},
}

MARKS = (500_000, 1_000_000, 2_000_000, 3_000_000)


def algo_of(row: str) -> Any:
    """The AlgoConfig of a row: ``ppo_laptop`` with the row's overrides."""
    from evonav.rl.algo import get_algo_config

    return get_algo_config({"preset": "ppo_laptop", **ROWS[row][0]})


def policy_of(row: str) -> Any:
    """The PolicyConfig of a row: ``crowdnav_laptop``, with :data:`POLICIES`' fields if any."""
    from evonav.rl.policies import PolicyConfig, get_policy_config

    base = get_policy_config("crowdnav_laptop")
    if row not in POLICIES:
        return base
    if isinstance(POLICIES[row], str):
        return get_policy_config(POLICIES[row])
    d = base.to_dict()
    for k, v in POLICIES[row].items():
        d[k] = {**d[k], **v} if isinstance(v, dict) else v
    return PolicyConfig.from_dict(d)


def run_row(row: str, steps: int, seed: int, every: int, episodes: int, outdir: Path) -> dict:
    over, crowd, what = ROWS[row]
    rec = run_one(algo_of(row), policy_of(row), EVAL_HUMANS, steps, seed, every, episodes,
                  outdir, crowd=crowd)
    rec.update(row=row, what=what, anneal=bool(over.get("lr_anneal")))
    return rec


def _sr_at(rec: dict, mark: int) -> float:
    rows = [r for r in rec["rows"] if r["env_steps"] <= mark * 1.02]
    return rows[-1]["SR"] if rows and rows[-1]["env_steps"] >= mark * 0.9 else float("nan")


def _ms(xs: list[float]) -> str:
    xs = [x for x in xs if np.isfinite(x)]
    if not xs:
        return "   -     "
    return f"{np.mean(xs):.2f}±{np.std(xs):.2f}" if len(xs) > 1 else f"{xs[0]:.2f}     "


def partial_from_log(log: Path, outdir: Path) -> list[str]:
    """Write ``<row>_s<seed>.partial.json`` for every run of ``log`` (this script's printed
    progress) that has no finished record: its checkpoints so far, marked ``"partial": true``.
    Returns the files written."""
    written, cur, rows = [], None, []

    def flush() -> None:
        if cur is None or not rows:
            return
        row, seed = cur
        if (outdir / f"{row}_s{seed}.json").exists():
            return
        path = outdir / f"{row}_s{seed}.partial.json"
        path.write_text(json.dumps({"row": row, "seed": seed, "what": ROWS[row][2], "partial": True,
                                    "env_steps": rows[-1]["env_steps"], "rows": rows}))
        written.append(str(path))

    for line in log.read_text().splitlines():
        if line.startswith("== "):
            flush()
            name, _, rest = line[3:].partition(": seed ")
            cur, rows = (name, int(rest.split(",")[0])), []
        elif cur is not None and line.startswith("env_steps="):
            rows.append({k: float(v) for k, v in (x.split("=") for x in line.split())})
    flush()
    return written


def import_learning(outdir: Path) -> list[str]:
    """Record the issue-11 runs of ``benchmarks/results/learning/laptop_H20_s*.json`` (today's
    ``ppo_laptop`` at 20 humans, 3M env-steps, 50 ``val`` episodes per checkpoint) as ``base``."""
    out = []
    for p in sorted((ROOT / "benchmarks" / "results" / "learning").glob("laptop_H20_s*.json")):
        rec = json.loads(p.read_text())
        dst = outdir / f"base_s{rec['seed']}.json"
        if not dst.exists():
            rec.update(row="base", what=ROWS["base"][2],
                       source=f"{p.relative_to(ROOT)}, {rec['episodes']} val episodes, no CPU-s")
            dst.write_text(json.dumps(rec))
            out.append(str(dst))
    return out


def load_runs(outdir: Path, row: str) -> list[dict]:
    """The recorded runs of ``row``: finished ones, and unfinished ones (``.partial.json``) for
    seeds with no finished record."""
    done = {p.name[:-5]: p for p in outdir.glob(f"{row}_s*.json") if not p.name.endswith(".partial.json")}
    part = {p.name[:-13]: p for p in outdir.glob(f"{row}_s*.partial.json")}
    paths = sorted(done.values()) + sorted(p for k, p in part.items() if k not in done)
    return [json.loads(p.read_text()) for p in paths]


def table(outdir: Path, rows: list[str]) -> str:
    lines = [f"{'row':<20} {'n':>2} {'steps':>9} {'SR last':>10} {'CR':>5} {'TR':>5} "
             + " ".join(f"{'SR@' + f'{m / 1e6:g}M':>10}" for m in MARKS)
             + f" {'best':>5} {'steps/CPU-s':>11} {'CPU-s':>6}  what"]
    for r in rows:
        recs = load_runs(outdir, r)
        if not recs:
            continue
        part = any(x.get("partial") for x in recs)
        for x in recs:
            x.setdefault("env_steps", x["rows"][-1]["env_steps"])
        last = [x["rows"][-1] for x in recs]
        cpu = [x["rows"][-1].get("cpu_s", x.get("cpu_s")) or np.nan for x in recs]
        rate = [x["rows"][-1]["env_steps"] / c for x, c in zip(recs, cpu)]
        lines.append(
            f"{r:<20} {len(recs):>2} {np.mean([x['env_steps'] for x in recs]):>9,.0f} "
            f"{_ms([x['SR'] for x in last]):>10} {np.mean([x['CR'] for x in last]):>5.2f} "
            f"{np.mean([x['TR'] for x in last]):>5.2f} "
            + " ".join(f"{_ms([_sr_at(x, m) for x in recs]):>10}" for m in MARKS)
            + f" {np.mean([max(y['SR'] for y in x['rows']) for x in recs]):>5.2f}"
            f" {np.mean(rate):>11,.0f} {np.mean(cpu):>6.0f}  {ROWS[r][2]}"
            + ("  [unfinished: stopped before its last checkpoint]" if part else "")
            + (f"  [{recs[0]['source']}]" if recs[0].get("source") else ""))
    return "\n".join(lines)


def plot(outdir: Path, rows: list[str], path: Path) -> None:
    """SR at 20 humans against env-steps and against training CPU-seconds, one line per run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), sharey=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, r in enumerate([r for r in rows if load_runs(outdir, r)]):  # one colour per row drawn
        for j, rec in enumerate(load_runs(outdir, r)):
            xs = [x["env_steps"] / 1e6 for x in rec["rows"]]
            cs = [x.get("cpu_s", np.nan) / 3600 for x in rec["rows"]]
            sr = [x["SR"] for x in rec["rows"]]
            kw = dict(color=colors[i % len(colors)], label=r if j == 0 else None, lw=1.4)
            axes[0].plot(xs, sr, **kw)
            axes[1].plot(cs, sr, **kw)
    axes[0].set_xlabel("env-steps (M)")
    axes[1].set_xlabel("training CPU-hours (evaluation excluded)")
    axes[0].set_ylabel(f"SR at {EVAL_HUMANS} humans (val, deterministic)")
    for a in axes:
        a.grid(alpha=0.3)
        a.set_ylim(0, 1)
    axes[0].legend(fontsize=8, loc="upper left")
    fig.suptitle("crowd_recipe: laptop network, CrowdNav++ reward, random setting")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rows", default="all")
    ap.add_argument("--steps", type=int, default=3_000_000)
    ap.add_argument("--every", type=int, default=250_000)
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "crowd_recipe"))
    ap.add_argument("--table-only", action="store_true")
    ap.add_argument("--plot", action="store_true", help="also write <out>/curves.png")
    ap.add_argument("--import-learning", action="store_true",
                    help="record benchmarks/results/learning/laptop_H20_s*.json as row base")
    ap.add_argument("--from-log", action="append", default=[],
                    help="record the unfinished runs of this progress log as <row>_s<seed>."
                         "partial.json (repeatable)")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    rows = list(ROWS) if args.rows == "all" else [r.strip() for r in args.rows.split(",")]
    bad = [r for r in rows if r not in ROWS]
    if bad:
        print(f"unknown rows {bad}; choose from {list(ROWS)}", file=sys.stderr)
        return 2
    outdir = Path(args.out)
    outdir.mkdir(parents=True, exist_ok=True)
    if args.import_learning:
        for w in import_learning(outdir):
            print(f"imported: {w}")
    for log in args.from_log:
        for w in partial_from_log(Path(log), outdir):
            print(f"unfinished run recorded: {w}")
    if not args.table_only:
        for r in rows:
            for s in [int(x) for x in args.seeds.split(",")]:
                path = outdir / f"{r}_s{s}.json"
                if path.exists():
                    continue
                print(f"== {r}: seed {s}, {args.steps:,} env-steps", flush=True)
                t = time.perf_counter()
                rec = run_row(r, args.steps, s, args.every, args.episodes, outdir)
                rec["total_wall_s"] = round(time.perf_counter() - t, 1)
                tmp = path.with_suffix(".tmp")
                tmp.write_text(json.dumps(rec))
                os.replace(tmp, path)
    print(f"SR at {EVAL_HUMANS} humans, val, deterministic; mean±std over seeds")
    text = table(outdir, rows)
    print(text)
    if args.table_only:
        (outdir / "table.txt").write_text(f"SR at {EVAL_HUMANS} humans, val ({args.episodes} "
                                          f"episodes), deterministic; mean±std over seeds\n{text}\n")
    if args.plot:
        plot(outdir, rows, outdir / "curves.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
