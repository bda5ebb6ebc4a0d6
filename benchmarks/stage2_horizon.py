"""What counting Stage II's outcomes at the full episode length costs (docs/fidelity.md, "Stage
II's T_short").

    .venv/bin/python benchmarks/stage2_horizon.py                       # smoke-scale proxy models
    .venv/bin/python benchmarks/stage2_horizon.py --episodes 50 --train-steps 400,4000 --fixture

For each model, the same ``stage2`` manifest episodes at the Stage II crowd size are evaluated
four ways (wall seconds after a warm-up, one torch thread, the evaluation batch of params):

* ``short``: Stage II as it was: every episode cut at ``--horizon`` (T_short) steps;
* ``full``: every episode evaluated at the full length (true futures for ITR / SD on all steps);
* ``short+replay``: ``short``, then each cut episode replayed from its seed to the full length
  for its outcome only, without the true futures (the humans' ORCA futures are what ITR / SD
  need, and the replay needs only the outcome);
* ``full+view``: what Stage II does now (:func:`evonav.rl.horizon.evaluate_short_full`): one
  full-length evaluation, its records truncated at T_short for the short view.

Columns: cut share at T_short, the full-length outcome shares, env-steps simulated, wall
seconds, the extra cost of each path over ``short``, ``same_outcomes`` (the replay's and the
view's full-length outcomes and lengths equal the ``full`` evaluation's on every episode) and
``same_short`` (the view's short rows equal the ``short`` evaluation's, every column but
``return``). The models
are proxy A2C policies trained with the CrowdNav++ reward for ``--train-steps`` env-steps (400 = the
smoke preset's K2) and, with ``--fixture``, the committed laptop model
(``tests/fixtures/trained_laptop_H5.zip``, 1M env-steps). Nothing is asserted.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def measure(pol, label: str, seeds, sim, h: int, horizon: int, batch: int) -> dict:
    """One model's three paths (see the module docstring)."""
    from evonav.rl.evaluate import evaluate_model
    from evonav.rl.horizon import evaluate_short_full

    evaluate_model(pol, seeds[:4], sim, human_nums=[h], horizon_steps=horizon, batch_size=batch)
    short, t_s = _timed(lambda: evaluate_model(pol, seeds, sim, human_nums=[h],
                                               horizon_steps=horizon, batch_size=batch)[0])
    full, t_f = _timed(lambda: evaluate_model(pol, seeds, sim, human_nums=[h],
                                              batch_size=batch)[0])
    rep, t_r = _timed(lambda: replay_cut(pol, short, sim, horizon, batch))
    view, t_v = _timed(lambda: evaluate_short_full(pol, seeds, sim, horizon_steps=horizon,
                                                   human_nums=[h], batch_size=batch))
    same = all(bool((t["outcome_full"].to_numpy() == full["outcome"].to_numpy()).all()
                    and (t["steps_full"].to_numpy() == full["steps"].to_numpy()).all())
               for t in (rep, view))
    cols = [c for c in short.columns if c != "return"]
    same_short = bool(view[cols].reset_index(drop=True).equals(short[cols].reset_index(drop=True)))
    cut = rep["cut"].astype(bool)
    n = len(rep)
    return {"model": label, "episodes": n, "H": h, "T_short": horizon,
            "cut_share": float(cut.mean()),
            "SR_full": float((rep["outcome_full"] == "success").mean()),
            "CR_full": float((rep["outcome_full"] == "collision").mean()),
            "TR_full": float((rep["outcome_full"] == "timeout").mean()),
            "TR_short": float(short["timeout"].mean()),
            "steps_short": int(short["steps"].sum()), "steps_full": int(full["steps"].sum()),
            "steps_replayed": int(rep.loc[cut, "steps_full"].sum()),
            "wall_short_s": round(t_s, 2), "wall_full_s": round(t_f, 2),
            "wall_short_replay_s": round(t_s + t_r, 2), "wall_full_view_s": round(t_v, 2),
            "extra_full": round(t_f / t_s - 1, 3), "extra_short_replay": round(t_r / t_s, 3),
            "extra_full_view": round(t_v / t_s - 1, 3),
            "same_outcomes": same, "same_short": same_short}


def replay_cut(pol, short: pd.DataFrame, sim, horizon: int, batch: int) -> pd.DataFrame:
    """``short`` with the full-length outcome of every episode cut at ``horizon``: each cut
    episode replayed from its seed without the true futures."""
    from evonav.sim.rollout import run_episodes

    out = short.copy()
    cut = (out["timeout"] & (out["steps"] >= horizon)).to_numpy()
    out["cut"] = cut
    out["outcome_full"], out["steps_full"] = out["outcome"].astype(str), out["steps"].astype(int)
    seeds = [int(s) for s in out.loc[cut, "seed"]]
    if seeds:
        cfg = sim.replace(compute_truth=False, danger_zone="circle")
        recs = {int(r.seed): r for r in run_episodes(pol, seeds, cfg, batch_size=min(batch, len(seeds)))}
        for i in out.index[cut]:
            r = recs[int(out.at[i, "seed"])]
            out.at[i, "outcome_full"], out.at[i, "steps_full"] = r.outcome, r.num_steps
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=50, help="E2 (laptop: 50)")
    ap.add_argument("--human-num", type=int, default=5, help="Stage II crowd size (laptop: 5)")
    ap.add_argument("--horizon", type=int, default=100, help="T_short")
    ap.add_argument("--train-steps", default="400", help="proxy trainings, comma separated")
    ap.add_argument("--fixture", action="store_true", help="also the committed laptop model")
    ap.add_argument("--batch-size", type=int, default=128)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "stage2_horizon.csv"))
    args = ap.parse_args()

    import torch

    from evonav.rl.evaluate import load_policy
    from evonav.rl.train import train_candidate
    from evonav.sim.config import SimConfig
    from evonav.sim.manifest import make_manifest

    torch.set_num_threads(1)
    sim = SimConfig(human_num=args.human_num)
    seeds = list(make_manifest("stage2", args.episodes).seeds)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in [int(x) for x in args.train_steps.split(",") if x]:
            res = train_candidate("crowdnav", "a2c_proxy", "proxy_a2c", sim, k, 0, Path(tmp) / str(k))
            pol = load_policy(res.model_path, "proxy_a2c")
            rows.append(measure(pol, f"proxy_a2c K={k}", seeds, sim, args.human_num,
                                args.horizon, args.batch_size))
            print(rows[-1], flush=True)
    if args.fixture:
        pol = load_policy(ROOT / "tests" / "fixtures" / "trained_laptop_H5.zip", "crowdnav_laptop")
        rows.append(measure(pol, "crowdnav_laptop 1M (fixture)", seeds, sim, args.human_num,
                            args.horizon, args.batch_size))
        print(rows[-1], flush=True)
    df = pd.DataFrame(rows)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    df.to_csv(args.out, index=False)
    print(df.to_string(index=False))


if __name__ == "__main__":
    main()
