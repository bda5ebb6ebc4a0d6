"""Speed of the evaluation path: metrics, rendering, end-to-end evaluation (prints a table).

Each row is compared with a reference measured in the same run:

* metrics -- ``episode_metrics`` (vectorised) vs a per-step Python loop written the way
  CrowdNav++'s env computes the test-phase Danger check (per step, per human, per horizon step);
  both must give the same intrusion counts.
* rendering -- ``render_frame`` on one reused axes (only moving parts redrawn) vs a fresh figure
  per frame; both rasterised with Agg.
* evaluation -- ``evaluate_episodes`` at batch 16 vs batch 1 (same seeds, identical tables),
  test phase (ground-truth futures on), H = 20.

    python benchmarks/metrics_eval.py [--episodes 32]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np


def _reference_intrusions(rec) -> tuple[int, float]:
    """Per-step loop, CrowdNav++ style: count danger steps and sum their min distances."""
    T = rec.num_steps
    n, s = 0, 0.0
    for t in range(1, T):  # terminal step never counts
        best = math.inf
        px, py = rec.robot_pos[t]
        for h in range(rec.num_humans):
            for k in range(rec.truth_future.shape[2]):
                qx, qy = rec.truth_future[t, h, k]
                d = math.hypot(qx - px, qy - py)
                if d < 0.6 and d < best:
                    best = d
        if best < math.inf:
            n += 1
            s += best
    return n, s


def _time(fn, repeat: int = 3) -> float:
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=32)
    args = ap.parse_args()

    from evonav.sim.config import SimConfig
    from evonav.sim.evaluate import evaluate_episodes
    from evonav.sim.manifest import make_manifest
    from evonav.sim.metrics import episode_metrics
    from evonav.sim.render import new_axes, render_frame

    cfg = SimConfig.preset("random")
    seeds = make_manifest("test", args.episodes)
    evaluate_episodes("orca", make_manifest("test", 2), cfg)  # warm numba caches
    rows = []

    # end-to-end evaluation
    for pol in ("orca", "social_force"):
        out = {}
        for bs in (16, 1):
            t0 = time.perf_counter()
            ev = evaluate_episodes(pol, seeds, cfg, batch_size=bs, keep_records=(bs == 16))
            out[bs] = (time.perf_counter() - t0, ev)
        (t16, e16), (t1, e1) = out[16], out[1]
        assert e16.episodes.equals(e1.episodes), "batch size changed the results"
        steps = int(e16.episodes["steps"].sum())
        rows.append((f"evaluate {pol} (H=20, truth on)", "env-steps/s", steps / t16,
                     "batch 1", steps / t1))
    records = e16.records  # social_force, batch 16

    # metrics
    t_vec = _time(lambda: [episode_metrics(r) for r in records])
    t_ref = _time(lambda: [_reference_intrusions(r) for r in records], repeat=1)
    for r in records:
        row = episode_metrics(r)
        n, s = _reference_intrusions(r)
        assert row["intrusion_steps"] == n and abs(row["intrusion_dist_sum_m"] - s) < 1e-9
    rows.append(("metrics per episode (all columns)", "episodes/s", len(records) / t_vec,
                 "per-step loop (ITR/SD only)", len(records) / t_ref))

    # rendering
    rec = max(records, key=lambda r: r.num_steps)
    frames = list(range(0, min(rec.num_steps + 1, 40)))
    ax = new_axes(dpi=70)

    def reuse():
        for t in frames:
            render_frame(rec, t, ax)
            ax.figure.canvas.draw()

    def fresh():
        for t in frames:
            a = render_frame(rec, t, new_axes(dpi=70))
            a.figure.canvas.draw()

    t_reuse = _time(reuse, repeat=2)
    t_fresh = _time(fresh, repeat=2)
    rows.append(("render_frame + Agg draw (reused axes)", "frames/s", len(frames) / t_reuse,
                 "fresh figure per frame", len(frames) / t_fresh))

    w = max(len(r[0]) for r in rows)
    print(f"{'what':<{w}}  {'unit':<12} {'ours':>10}  {'reference':<28} {'ref':>10}  {'ratio':>6}")
    for what, unit, ours, refname, ref in rows:
        print(f"{what:<{w}}  {unit:<12} {ours:>10.1f}  {refname:<28} {ref:>10.1f}  "
              f"{ours / ref:>5.1f}x")


if __name__ == "__main__":
    main()
