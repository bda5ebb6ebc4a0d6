"""Copy the small result files of finished ``replication@<method>`` runs into a committed results
folder, and rebuild the replication table there against a committed main table.

    python scripts/snapshot_replication.py DST MAIN RUN_ROOT [RUN_ROOT ...]

Each RUN_ROOT is a repository folder that ran one or more ``replication`` entries (``out/
replication/<method>/``); MAIN is the committed main-table folder whose final rows
(``tidy_final_<method>_<setting>.csv``, :mod:`scripts.snapshot_results`) give the spread over
training seeds; DST (e.g. ``docs/results/laptop-h20/replication``) gets, per method:

- ``replication_<method>.csv`` and ``metrics_replication_<method>.json`` (the stage's own files),
  ``tidy_replication_<method>.csv`` (the winners' final rows at every H);
- ``winner_<method>_s<seed>.py``, each search seed's winner;
- ``searches.csv``: one row per method x search seed x search stage (wall, env-steps, training
  CPU-s, winner id, status) from the stages' ``run.json`` / ``metrics.json``;
- ``entry_times.csv``: one row per entry, the stage run's wall and CPU (its process, its
  trainings, searches and final), and the run root's dataset stage runs, so an entry's time end to
  end in a fresh clone is dataset + replication;

and, for every method found, ``replication_table.{csv,md,png}`` and ``metrics.json`` from
:mod:`evonav.stages.replication_table` run on those files and MAIN's final rows; ``params.yaml``
is the first run root's; ``tables.md``: the replication table, each entry's time and each
search's spend, generated from those files (no prose of its own). A run root whose ``params.yaml`` differs from the first in any group
except ``replication`` is refused: the table would mix protocols.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

import pandas as pd
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from evonav.search.budget import METHOD_STAGES  # noqa: E402
from scripts.snapshot_results import _training_cpu  # noqa: E402


def _json(p: Path) -> dict[str, Any]:
    return json.loads(p.read_text()) if p.is_file() else {}


def _run_cpu(d: dict[str, Any]) -> float:
    return float(d.get("cpu_s") or 0) + float(d.get("cpu_children_s") or 0)


def _searches(rep: Path, method: str) -> list[dict[str, Any]]:
    rows = []
    for sd in sorted((rep / "runs").glob("seed*"), key=lambda p: int(p.name[4:])):
        for st in METHOD_STAGES[method]:
            rj, mj = _json(sd / st / "run.json"), _json(sd / st / "metrics.json")
            if not rj and not mj:
                continue
            rows.append({"method": method, "search_seed": int(sd.name[4:]), "stage": st,
                         "status": rj.get("status"), "started": rj.get("started"),
                         "wall_s": rj.get("wall_s"), "env_steps": mj.get("env_steps"),
                         "train_cpu_s": mj.get("train_cpu_s"), "best_id": mj.get("best_id")})
    return rows


def _entry_time(root: Path, rep: Path, method: str, searches: list[dict[str, Any]]
                ) -> list[dict[str, Any]]:
    rows = []
    for rj in sorted((root / "data" / "trajectories").glob("*/run.json")):
        d = _json(rj)
        rows.append({"method": method, "run": f"dataset ({rj.parent.name})",
                     "started": d.get("started"), "ended": d.get("ended"),
                     "wall_s": d.get("wall_s"), "cpu_s": round(_run_cpu(d), 1),
                     "training_cpu_s": None})
    d = _json(rep / "run.json")
    final_cpu = _training_cpu(rep / "final") or 0.0  # the protocol's tidy.csv, one value per run
    search_cpu = sum(float(r["train_cpu_s"] or 0) for r in searches)
    rows.append({"method": method, "run": f"replication@{method}", "started": d.get("started"),
                 "ended": d.get("ended"), "wall_s": d.get("wall_s"),
                 "cpu_s": round(_run_cpu(d), 1),
                 "training_cpu_s": round(search_cpu + final_cpu, 1)})
    return rows


def _same_protocol(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    keys = (set(a) | set(b)) - {"replication"}
    return sorted(k for k in keys if a.get(k) != b.get(k))


def snapshot(dst: Path, main: Path, roots: list[Path]) -> list[str]:
    """Copy every entry the run roots hold into ``dst`` and rebuild the table; returns the
    methods snapshotted (refuses a run root whose protocol differs from the first's)."""
    dst.mkdir(parents=True, exist_ok=True)
    params0: dict[str, Any] | None = None
    methods: list[str] = []
    searches: list[dict[str, Any]] = []
    times: list[dict[str, Any]] = []
    for root in roots:
        params = yaml.safe_load((root / "params.yaml").read_text())
        if params0 is None:
            params0 = params
            shutil.copyfile(root / "params.yaml", dst / "params.yaml")
        elif diff := _same_protocol(params0, params):
            raise SystemExit(f"{root}: params.yaml differs from {roots[0]}'s in {diff}; "
                             f"the replication table would mix protocols")
        for rep in sorted((root / "out" / "replication").glob("*/replication.csv")):
            m, folder = rep.parent.name, rep.parent
            if m not in METHOD_STAGES or m in methods:
                continue
            methods.append(m)
            shutil.copyfile(rep, dst / f"replication_{m}.csv")
            if (folder / "metrics.json").is_file():
                shutil.copyfile(folder / "metrics.json", dst / f"metrics_replication_{m}.json")
            if (folder / "final" / "tidy.csv").is_file():
                shutil.copyfile(folder / "final" / "tidy.csv", dst / f"tidy_replication_{m}.csv")
            for sd in (folder / "runs").glob("seed*"):
                w = sd / METHOD_STAGES[m][-1] / "best" / "reward.py"
                if w.is_file():
                    shutil.copyfile(w, dst / f"winner_{m}_s{sd.name[4:]}.py")
            s = _searches(folder, m)
            searches += s
            times += _entry_time(root, folder, m, s)
    if not methods:
        raise SystemExit(f"no out/replication/<method>/replication.csv under {roots}")
    pd.DataFrame(searches).to_csv(dst / "searches.csv", index=False)
    pd.DataFrame(times).to_csv(dst / "entry_times.csv", index=False)
    _table(dst, main, params0 or {}, methods)
    (dst / "tables.md").write_text(tables_md(dst))
    return methods


def tables_md(dst: Path) -> str:
    """Markdown generated from a snapshot folder: the replication table, each entry's wall and
    CPU time (dataset + replication, as a fresh clone runs them), each search's spend."""
    out = ["## Replication table", "", (dst / "replication_table.md").read_text().rstrip(), ""]
    t = pd.read_csv(dst / "entry_times.csv")
    out += ["## Entry times", "",
            "| entry | runs | wall (min) | stage processes CPU-s | trainings CPU-s | CPU-h |",
            "|---|---|---|---|---|---|"]
    for m, g in t.groupby("method", sort=False):
        wall = float(g["wall_s"].fillna(0).sum())
        cpu, tr = float(g["cpu_s"].fillna(0).sum()), float(g["training_cpu_s"].fillna(0).sum())
        out.append(f"| replication@{m} | {', '.join(g['run'])} | {wall / 60:.1f} | {cpu:,.0f} | "
                   f"{tr:,.0f} | {(cpu + tr) / 3600:.2f} |")
    s = pd.read_csv(dst / "searches.csv")
    out += ["", "## Search spend per search seed", "",
            "| method | search seed | stages | wall (min) | env-steps trained | training CPU-s | winner |",
            "|---|---|---|---|---|---|---|"]
    for (m, seed), g in s.groupby(["method", "search_seed"], sort=False):
        out.append(f"| {m} | {int(seed)} | {' '.join(g['stage'])} | "
                   f"{float(g['wall_s'].fillna(0).sum()) / 60:.1f} | "
                   f"{int(g['env_steps'].fillna(0).sum()):,} | "
                   f"{float(g['train_cpu_s'].fillna(0).sum()):,.0f} | {g['best_id'].iloc[-1]} |")
    return "\n".join(out) + "\n"


def _table(dst: Path, main: Path, params: dict[str, Any], methods: list[str]) -> None:
    """:mod:`evonav.stages.replication_table` on the copied entries and MAIN's final rows, in a
    scratch root laid out like a pipeline's ``out/``."""
    from evonav.stages import replication_table
    from evonav.stages.replication import config_from_params

    setting = config_from_params(params, methods[0]).setting
    p = {**params, "replication": {**(params.get("replication") or {}), "methods": methods}}
    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        for m in methods:
            (t / "out" / "replication" / m).mkdir(parents=True)
            shutil.copyfile(dst / f"replication_{m}.csv", t / "out" / "replication" / m / "replication.csv")
            src = main / f"tidy_final_{m}_{setting}.csv"
            if src.is_file():
                (t / "out" / f"final_{m}" / setting).mkdir(parents=True)
                shutil.copyfile(src, t / "out" / f"final_{m}" / setting / "tidy.csv")
        replication_table.run(p, t / "out" / "replication_table", root=t)
        for name in ("replication_table.csv", "replication_table.md", "replication_table.png",
                     "metrics.json"):
            shutil.copyfile(t / "out" / "replication_table" / name, dst / name)
    print((dst / "replication_table.md").read_text())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dst", type=Path)
    ap.add_argument("main", type=Path, help="the committed main-table folder (its tidy_final_*)")
    ap.add_argument("run_roots", type=Path, nargs="+")
    a = ap.parse_args(argv)
    methods = snapshot(a.dst, a.main, a.run_roots)
    print(f"{a.dst}: {', '.join(methods)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
