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

``--merge`` adds a run of some settings (or some stages) to a folder that holds others, e.g.
one setting's half run in two parts on machines that do not keep ``out/`` (searches, then final
rows with the winners put back by ``scripts/restore_winners.py``): the per-setting files are
copied as usual; ``tidy_baselines_learned.csv`` and ``episodes.csv.gz`` keep their rows of the
other settings and get this run's; ``stage_times.csv`` gets this run's stage runs, each replacing
the folder's earlier runs of that stage for the same settings (a shared stage's runs are matched
to the half they served, :mod:`evonav.report.stage_times`); ``params.yaml`` is kept when this
run's differs from it only in ``settings`` (else this run's is written as
``params_<settings>.yaml`` and the differing groups are printed); the run's own (partial) main
table is not copied: rebuild it from the merged folder with ``python -m
evonav.report.snapshot_table DST`` and the claims with ``python -m evonav.report.claims DST``.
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

from evonav.report.claims import episode_rows, snapshot_tidy  # noqa: E402
from evonav.report.stage_times import serving_setting  # noqa: E402

SEARCH = ("stage1", "stage2", "stage3", "eureka", "card")
FINAL = ("final_evonav", "final_eureka", "final_card")
WINNERS = {"stage3": "stage3/{s}/best/reward.py", "eureka": "eureka/{s}/best/reward.py",
           "card": "card/{s}/best/reward.py"}


def _copy(src: Path, dst: Path, copied: list[str]) -> None:
    if src.is_file():
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, dst)
        copied.append(dst.name)


def _training_cpu(folder: Path) -> float | None:
    """CPU seconds of a stage's trainings, which run in worker processes its ``run.json`` does
    not count: the search stages' ``metrics.json`` (``train_cpu_s``), the final stages'
    ``tidy.csv`` (one value per run)."""
    m = folder / "metrics.json"
    if m.is_file():
        v = json.loads(m.read_text()).get("train_cpu_s")
        if v is not None:
            return float(v)
    t = folder / "tidy.csv"
    if t.is_file():
        d = pd.read_csv(t)
        if "train_cpu_s" in d and "run_key" in d:
            return float(d.drop_duplicates("run_key")["train_cpu_s"].sum())
    return None


def _stage_times(run_root: Path) -> pd.DataFrame:
    """One row per stage run (``run.json`` under ``out/`` and ``data/trajectories/``, not the
    protocol's or a search's per-run folders): wall, the stage process's CPU, its trainings' CPU."""
    rows = []
    found = [*sorted((run_root / "out").glob("**/run.json")),
             *sorted((run_root / "data" / "trajectories").glob("*/run.json"))]
    for rj in found:
        rel = rj.parent.relative_to(run_root)
        if "runs" in rel.parts:
            continue  # the protocol's per-run folders, a replicated search's stages
        d = json.loads(rj.read_text())
        cpu = float(d.get("cpu_s") or 0) + float(d.get("cpu_children_s") or 0)
        tr = _training_cpu(rj.parent)
        rows.append({"folder": str(rel), "stage": d.get("stage"), "status": d.get("status"),
                     "started": d.get("started"), "ended": d.get("ended"),
                     "wall_s": d.get("wall_s"), "cpu_s": round(cpu, 1),
                     "training_cpu_s": None if tr is None else round(tr, 1)})
    return pd.DataFrame(rows).sort_values("started") if rows else pd.DataFrame()


def _episodes(run_root: Path, tidy: pd.DataFrame) -> pd.DataFrame:
    """Per-episode outcome flags behind every tidy run (:func:`evonav.report.claims.episode_rows`),
    and the classical policies' episodes of the snapshot's settings."""
    ce = run_root / "out" / "baselines_classical" / "episodes.csv"
    rows = episode_rows(run_root, tidy, ce if ce.is_file() else None)
    if rows is None:
        raise FileNotFoundError(f"{run_root}: a run folder of the tidy rows has no episodes.csv")
    return rows[(rows["train_seed"] != -1) | rows["setting"].isin(set(tidy["setting"]))]


def _copy_setting(out: Path, dst: Path, s: str, copied: list[str]) -> None:
    """One setting's files: the search stages' metrics / history / costs, the winners and the
    final stages' per-seed rows."""
    for st in SEARCH:
        _copy(out / st / s / "metrics.json", dst / f"metrics_{st}_{s}.json", copied)
        _copy(out / st / s / "history.csv", dst / f"history_{st}_{s}.csv", copied)
        _copy(out / st / s / "costs.csv", dst / f"costs_{st}_{s}.csv", copied)
    for st, pat in WINNERS.items():
        _copy(out / pat.format(s=s), dst / f"winner_{st}_{s}.py", copied)
    for st in FINAL:
        _copy(out / st / s / "tidy.csv", dst / f"tidy_{st}_{s}.csv", copied)


def _merge_rows(old: Path, new: pd.DataFrame, settings: list[str], key: str = "setting"
                ) -> pd.DataFrame:
    """``old``'s rows of the other settings, then ``new``'s of ``settings``."""
    keep = pd.read_csv(old) if old.is_file() else pd.DataFrame()
    if len(keep) and key in keep:
        keep = keep[~keep[key].isin(settings)]
    if len(new) and key in new:
        new = new[new[key].isin(settings)]
    return pd.concat([keep, new], ignore_index=True)


def _params_merge(run_root: Path, dst: Path, settings: list[str], copied: list[str]) -> None:
    """Keep ``dst/params.yaml`` when the run's params differ from it only in ``settings``."""
    import yaml

    src, cur = run_root / "params.yaml", dst / "params.yaml"
    if not src.is_file():
        return
    if not cur.is_file():
        _copy(src, cur, copied)
        return
    a, b = yaml.safe_load(src.read_text()) or {}, yaml.safe_load(cur.read_text()) or {}
    diff = sorted(k for k in set(a) | set(b) if k != "settings" and a.get(k) != b.get(k))
    if diff:
        name = f"params_{'_'.join(settings)}.yaml"
        _copy(src, dst / name, copied)
        print(f"params: this run differs from {cur} in {diff}; written as {name}")


def snapshot(run_root: Path, dst: Path, settings: list[str], table_dir: str = "table_main",
             merge: bool = False) -> list[str]:
    """Copy the files listed in the module docstring; ``table_dir``: the ``table_main`` output
    folder under ``out/`` (another one when the table was made by hand from a partial run);
    ``merge``: add this run's settings to a folder holding others (module docstring)."""
    out = run_root / "out"
    copied: list[str] = []
    dst.mkdir(parents=True, exist_ok=True)
    if merge:
        return _snapshot_merge(run_root, dst, settings, copied)
    for s in settings:
        _copy_setting(out, dst, s, copied)
    _copy(out / "baselines_learned" / "tidy.csv", dst / "tidy_baselines_learned.csv", copied)
    _copy(out / "baselines_classical" / "summary.csv", dst / "classical_summary.csv", copied)
    tm = out / table_dir
    for name, new in (("main_table.csv", None), ("main_table.md", None), ("per_h.csv", None),
                      ("claims.md", "claims_run.md"), ("bars.png", "main_table_bars.png"),
                      ("metrics.json", "metrics_table_main.json")):
        _copy(tm / name, dst / (new or name), copied)
    _copy(run_root / "params.yaml", dst / "params.yaml", copied)
    times = _stage_times(run_root)
    if len(times):
        times.to_csv(dst / "stage_times.csv", index=False)
        copied.append("stage_times.csv")
    tidy = pd.concat([pd.read_csv(dst / f) for f in sorted(copied) if f.startswith("tidy_")],
                     ignore_index=True)
    _episodes(run_root, tidy).to_csv(dst / "episodes.csv.gz", index=False,
                                     compression={"method": "gzip", "mtime": 0})  # same bytes each time
    copied.append("episodes.csv.gz")
    return copied


def _snapshot_merge(run_root: Path, dst: Path, settings: list[str], copied: list[str]
                    ) -> list[str]:
    out = run_root / "out"
    part: list[Path] = []  # this run's final-evaluation tables
    for s in settings:
        _copy_setting(out, dst, s, copied)
        part += [out / st / s / "tidy.csv" for st in FINAL if (out / st / s / "tidy.csv").is_file()]
    bl = out / "baselines_learned" / "tidy.csv"
    if bl.is_file():
        _merge_rows(dst / "tidy_baselines_learned.csv", pd.read_csv(bl), settings).to_csv(
            dst / "tidy_baselines_learned.csv", index=False)
        copied.append("tidy_baselines_learned.csv")
        part.append(bl)
    _copy(out / "baselines_classical" / "summary.csv", dst / "classical_summary.csv", copied)
    _params_merge(run_root, dst, settings, copied)
    times = _stage_times(run_root)
    if len(times):
        old = dst / "stage_times.csv"
        prev = pd.read_csv(old) if old.is_file() else pd.DataFrame()
        if len(prev):  # a stage this run re-ran for its settings replaces that half's runs of it
            # (a shared stage's old runs of the other settings stay)
            prev = prev[~(prev["stage"].isin(set(times["stage"]))
                          & serving_setting(prev).isin(settings))]
        both = pd.concat([prev, times], ignore_index=True)
        both.drop_duplicates(["folder", "started"], keep="last").sort_values("started").to_csv(
            old, index=False)
        copied.append("stage_times.csv")
    if part:
        tidy = pd.concat([pd.read_csv(p) for p in part], ignore_index=True)
        tidy = tidy[tidy["setting"].isin(settings)]
        eps = dst / "episodes.csv.gz"
        _merge_rows(eps, _episodes(run_root, tidy), settings).to_csv(
            eps, index=False, compression={"method": "gzip", "mtime": 0})
        copied.append("episodes.csv.gz")
    return copied


def summary_md(dst: Path, settings: list[str]) -> str:
    """Markdown tables generated from a snapshot folder: the stages' wall and CPU time, each
    search's spend against the budget, and SR per H of every learned row (mean ± std over
    training seeds, percent)."""
    lines = []
    t = pd.read_csv(dst / "stage_times.csv") if (dst / "stage_times.csv").is_file() else None
    if t is not None and len(t):
        lines += ["| stage run | started (UTC) | wall | stage process CPU-s | its trainings' CPU-s | status |",
                  "|---|---|---|---|---|---|"]
        for _, r in t.iterrows():
            tr = r.get("training_cpu_s")
            lines.append(f"| `{r['folder']}` | {str(r['started'])[11:19]} | "
                         f"{float(r['wall_s']) / 60:.1f} min | {float(r['cpu_s']):,.0f} | "
                         f"{'–' if pd.isna(tr) else format(float(tr), ',.0f')} | {r['status']} |")
        cpu = t["cpu_s"].sum() + t["training_cpu_s"].fillna(0).sum()
        lines += ["", f"Sum of the stage runs: {t['wall_s'].sum() / 3600:.2f} h wall, "
                      f"{cpu / 3600:.2f} CPU-h (stage processes and their trainings).", ""]
    rows = []
    for s in settings:
        for st in SEARCH[1:]:
            p = dst / f"metrics_{st}_{s}.json"
            if not p.is_file():
                continue
            m = json.loads(p.read_text())
            b = m.get("budget") or {}
            rows.append(f"| {s} | {st} | {int(m.get('env_steps') or 0):,} | "
                        f"{format(int(b['budget_env_steps']), ',') if b.get('budget_env_steps') else '–'} | "
                        f"{float(m.get('train_cpu_s') or 0):,.0f} | {m.get('best_id')} |")
    if rows:
        lines += ["| setting | search stage | env-steps trained | budget | training CPU-s | winner |",
                  "|---|---|---|---|---|---|", *rows, ""]
    frames = [pd.read_csv(f) for f in snapshot_tidy(dst)]
    if not frames:
        return "\n".join(lines) + "\n"
    tidy = pd.concat(frames, ignore_index=True)
    tidy = tidy[tidy["setting"].isin(settings)]
    hs = sorted(tidy["H"].unique())
    lines += ["| setting | row | K (env-steps) | " + " | ".join(f"SR at H = {h}" for h in hs) + " |",
              "|---|---|---|" + "---|" * len(hs)]
    for (s, label), g in tidy.groupby(["setting", "label"], sort=False):
        cells = []
        for h in hs:
            v = 100 * g[g["H"] == h]["SR"].to_numpy(dtype=float)
            cells.append(f"{v.mean():.1f} ± {v.std(ddof=1):.1f}" if len(v) > 1 else
                         (f"{v.mean():.1f}" if len(v) else "–"))
        lines.append(f"| {s} | {label} | {int(g['train_steps'].iloc[0]):,} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_root", type=Path)
    ap.add_argument("dst", type=Path)
    ap.add_argument("--settings", nargs="+", default=["random", "no_random"])
    ap.add_argument("--table-dir", default="table_main",
                    help="the main table's folder under out/ (default table_main)")
    ap.add_argument("--merge", action="store_true",
                    help="add this run's settings to a folder holding others (see the docstring)")
    a = ap.parse_args(argv)
    files = snapshot(a.run_root, a.dst, a.settings, a.table_dir, merge=a.merge)
    every = a.settings
    if a.merge:  # the summary covers every setting the folder now holds
        every = [s for s in ("random", "no_random")
                 if any(a.dst.glob(f"*_{s}.*")) or s in a.settings]
    (a.dst / "summary.md").write_text(summary_md(a.dst, every))
    print(f"{a.dst}: {len(files) + 1} files")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
