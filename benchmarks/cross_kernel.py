"""What a rerun on other CPU kernels changes: outcomes and floats under two kernel families.

    .venv/bin/python benchmarks/cross_kernel.py                 # native vs the portable family
    .venv/bin/python benchmarks/cross_kernel.py --episodes 100 --steps 20000

Each family runs in its own subprocess (``run`` mode), with the same code, packages and seeds:

* ``native``: the kernels torch and MKL pick on this CPU;
* ``portable``: ``ATEN_CPU_CAPABILITY=default`` (torch's non-vectorised kernels) and
  ``MKL_ENABLE_INSTRUCTIONS=SSE4_2`` (MKL's oldest code path), as a second CPU kind would.

In each family: (a) the committed policy ``tests/fixtures/trained_laptop_H5.zip`` is evaluated on
the ``test`` manifest at H = 5 and 20; (b) one small configuration is retrained from scratch
(CrowdNav++'s reward, ``ppo_laptop``, ``crowdnav_laptop``, 5 humans, ``--steps`` env-steps, seed
0) and evaluated the same way. The table says, per part and H, how many episodes end with
another outcome, how many differ in any float, the largest float difference, and whether the
retrained weights are bit-identical. Written to ``benchmarks/results/cross_kernel.txt``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = ROOT / "tests" / "fixtures" / "trained_laptop_H5.zip"
FAMILIES = {"native": {}, "portable": {"ATEN_CPU_CAPABILITY": "default",
                                       "MKL_ENABLE_INSTRUCTIONS": "SSE4_2"}}
HS = (5, 20)


def run(out: Path, episodes: int, steps: int) -> None:
    """One family: evaluate the fixture and a fresh small training; write CSVs + digest."""
    import torch

    from evonav.kernels import kernel_key
    from evonav.rl.evaluate import evaluate_model, load_policy
    from evonav.rl.train import resolve_sim_config, train_candidate
    from evonav.sim.manifest import make_manifest

    torch.set_num_threads(1)
    sim = resolve_sim_config({"setting": "random", "human_num": 5})
    seeds = make_manifest("test", episodes).seeds
    ep, _ = evaluate_model(load_policy(FIXTURE, "crowdnav_laptop"), seeds, sim, human_nums=HS)
    ep.to_csv(out / "fixture.csv", index=False)
    r = train_candidate("crowdnav", "ppo_laptop", "crowdnav_laptop", sim, steps, 0, out / "train",
                        log_formats=())
    assert r.ok, r.failure
    pol = load_policy(r.model_path, "crowdnav_laptop")
    sd = pol.model.policy.state_dict()
    digest = hashlib.sha256(b"".join(v.numpy().tobytes() for v in sd.values())).hexdigest()
    ep, _ = evaluate_model(pol, seeds, sim, human_nums=HS)
    ep.to_csv(out / "retrained.csv", index=False)
    (out / "meta.json").write_text(json.dumps({"kernel_key": kernel_key(), "weights": digest,
                                               "env_steps": r.env_steps, "cpu_s": r.cpu_s}))


def compare(a: pd.DataFrame, b: pd.DataFrame, h: int) -> dict:
    a, b = a[a["H"] == h].reset_index(drop=True), b[b["H"] == h].reset_index(drop=True)
    floats = [c for c in a.columns if pd.api.types.is_float_dtype(a[c])]
    diff = np.abs(a[floats].to_numpy(float) - b[floats].to_numpy(float))
    diff = np.where(np.isnan(diff), 0.0, diff)
    return {"episodes": len(a), "outcome_changed": int((a["outcome"] != b["outcome"]).sum()),
            "steps_changed": int((a["steps"] != b["steps"]).sum()),
            "float_differs": int((diff > 0).any(axis=1).sum()), "max_abs_diff": float(diff.max()),
            "max_col": floats[int(np.argmax(diff.max(axis=0)))]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--steps", type=int, default=30_000)
    ap.add_argument("--run", metavar="OUT", help=argparse.SUPPRESS)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "cross_kernel.txt"))
    args = ap.parse_args()
    if args.run:
        return run(Path(args.run), args.episodes, args.steps)
    res: dict[str, Path] = {}
    with tempfile.TemporaryDirectory() as d:
        for fam, env in FAMILIES.items():
            out = Path(d) / fam
            out.mkdir()
            subprocess.run([sys.executable, __file__, "--run", str(out), "--episodes",
                            str(args.episodes), "--steps", str(args.steps)],
                           env={**os.environ, **env}, check=True, cwd=ROOT)
            res[fam] = out
        meta = {f: json.loads((p / "meta.json").read_text()) for f, p in res.items()}
        lines = [f"# {__doc__.splitlines()[0]}", f"# {' '.join(sys.argv)}"]
        lines += [f"{f}: {m['kernel_key']}  (retraining {m['env_steps']} env-steps, "
                  f"{m['cpu_s']:.0f} CPU-s)" for f, m in meta.items()]
        same_w = meta["native"]["weights"] == meta["portable"]["weights"]
        lines.append(f"retrained weights bit-identical across families: {same_w}")
        lines.append(f"{'part':<10} {'H':>3} {'episodes':>8} {'outcome≠':>9} {'steps≠':>7} "
                     f"{'float≠':>7} {'max |Δ|':>10}  in column")
        for part in ("fixture", "retrained"):
            a, b = (pd.read_csv(res[f] / f"{part}.csv") for f in ("native", "portable"))
            for h in HS:
                c = compare(a, b, h)
                lines.append(f"{part:<10} {h:>3} {c['episodes']:>8} {c['outcome_changed']:>9} "
                             f"{c['steps_changed']:>7} {c['float_differs']:>7} "
                             f"{c['max_abs_diff']:>10.3g}  {c['max_col']}")
    text = "\n".join(lines) + "\n"
    print(text)
    Path(args.out).write_text(text)


if __name__ == "__main__":
    main()
