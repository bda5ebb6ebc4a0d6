"""Copy the small result files of a finished pipeline run into a committed results folder.

    python scripts/snapshot_results.py RUN_ROOT docs/results/<name> [--settings no_random ...]

RUN_ROOT is the repository folder the run made ``out/`` in. The folder gets, per setting, the
search stages' ``metrics.json`` / ``history.csv`` / ``costs.csv`` and winners, the final stages'
per-seed rows (``tidy_*.csv``), the main table (``main_table.*``, ``per_h.csv``, the figure,
``claims.md``), the classical summary, ``stage_times.csv`` (wall and CPU seconds of every stage
run, from its ``run.json``), ``params.yaml`` (the run's own) and ``episodes.csv.gz``: one row
per learned run x H x test episode (label, setting, H, training seed, scenario, outcome flags)
plus the classical policies' episodes, so the claims of the snapshot use the paired
per-scenario statistics (:func:`evonav.report.claims.load_snapshot`). Models, notebooks and
the run cache stay in the run.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from evonav.report.claims import RATES, CLASSICAL  # noqa: E402

SEARCH = ("stage1", "stage2", "stage3", "eureka", "card")
FINAL = ("final_evonav", "final_eureka", "final_card")
WINNERS = {"stage3": "stage3/{s}/best/reward.py", "eureka": "eureka/{s}/best/reward.py",
           "card": "card/{s}/best/reward.py"}


def _copy(src: Path, dst: Path, copied: list[str]) -> None:
    if src.is_file():
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, dst)
        copied.append(dst.name)


def _stage_times(out: Path) -> pd.DataFrame:
    rows = []
    for rj in sorted(out.glob("**/run.json")):
        if "runs" in rj.relative_to(out).parts[:-1] and rj.parent.name.startswith("seed"):
            continue  # the protocol's per-run folders
        d = json.loads(rj.read_text())
        rows.append({"folder": str(rj.parent.relative_to(out.parent)), "stage": d.get("stage"),
                     "status": d.get("status"), "started": d.get("started"),
                     "ended": d.get("ended"), "wall_s": d.get("wall_s"),
                     "cpu_s": round(float(d.get("cpu_s") or 0) + float(d.get("cpu_children_s") or 0), 1)})
    return pd.DataFrame(rows).sort_values("started") if rows else pd.DataFrame()


def _episodes(run_root: Path, tidy: pd.DataFrame) -> pd.DataFrame:
    """Per-episode outcome flags behind every tidy run, and the classical policies' episodes."""
    frames = []
    for folder, g in tidy.drop_duplicates("run_folder").groupby("run_folder", sort=True):
        p = run_root / str(folder) / "eval" / "episodes.csv"
        if not p.is_file():
            p = run_root / str(folder) / "episodes.csv"
        e = pd.read_csv(p)
        first = g.iloc[0]
        frames.append(pd.DataFrame({"label": first["label"], "setting": first["setting"],
                                    "H": e["H"].astype(int), "train_seed": int(first["train_seed"]),
                                    "scenario": e["seed"].astype(int),
                                    **{c: e[c].astype(int) for c, _ in RATES.values()}}))
    ce = run_root / "out" / "baselines_classical" / "episodes.csv"
    if ce.is_file():
        e = pd.read_csv(ce)
        e = e[e["policy"].isin(list(CLASSICAL)) & e["setting"].isin(set(tidy["setting"]))]
        frames.append(pd.DataFrame({"label": e["policy"].map(CLASSICAL), "setting": e["setting"],
                                    "H": e["H"].astype(int), "train_seed": -1,
                                    "scenario": e["seed"].astype(int),
                                    **{c: e[c].astype(int) for c, _ in RATES.values()}}))
    return pd.concat(frames, ignore_index=True)


def snapshot(run_root: Path, dst: Path, settings: list[str]) -> list[str]:
    out = run_root / "out"
    copied: list[str] = []
    dst.mkdir(parents=True, exist_ok=True)
    for s in settings:
        for st in SEARCH:
            _copy(out / st / s / "metrics.json", dst / f"metrics_{st}_{s}.json", copied)
            _copy(out / st / s / "history.csv", dst / f"history_{st}_{s}.csv", copied)
            _copy(out / st / s / "costs.csv", dst / f"costs_{st}_{s}.csv", copied)
        for st, pat in WINNERS.items():
            _copy(out / pat.format(s=s), dst / f"winner_{st}_{s}.py", copied)
        for st in FINAL:
            _copy(out / st / s / "tidy.csv", dst / f"tidy_{st}_{s}.csv", copied)
    _copy(out / "baselines_learned" / "tidy.csv", dst / "tidy_baselines_learned.csv", copied)
    _copy(out / "baselines_classical" / "summary.csv", dst / "classical_summary.csv", copied)
    tm = out / "table_main"
    for name, new in (("main_table.csv", None), ("main_table.md", None), ("per_h.csv", None),
                      ("claims.md", "claims_run.md"), ("bars.png", "main_table_bars.png"),
                      ("metrics.json", "metrics_table_main.json")):
        _copy(tm / name, dst / (new or name), copied)
    _copy(run_root / "params.yaml", dst / "params.yaml", copied)
    times = _stage_times(out)
    if len(times):
        times.to_csv(dst / "stage_times.csv", index=False)
        copied.append("stage_times.csv")
    tidy = pd.concat([pd.read_csv(dst / f) for f in sorted(copied) if f.startswith("tidy_")],
                     ignore_index=True)
    _episodes(run_root, tidy).to_csv(dst / "episodes.csv.gz", index=False)
    copied.append("episodes.csv.gz")
    return copied


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_root", type=Path)
    ap.add_argument("dst", type=Path)
    ap.add_argument("--settings", nargs="+", default=["random", "no_random"])
    a = ap.parse_args(argv)
    files = snapshot(a.run_root, a.dst, a.settings)
    print(f"{a.dst}: {len(files)} files")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
