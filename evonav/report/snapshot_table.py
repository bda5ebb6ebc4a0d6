"""The main table rebuilt from a committed results folder (``docs/results/<name>``), for a
snapshot whose settings come from separate runs (``scripts/snapshot_results.py --merge``): the
same cells, markdown, LaTeX, per-H summary, figure and headline as stage ``table_main``
(:mod:`evonav.stages.table_main`), read from the folder's ``tidy_*.csv`` (the ablation's left
out), ``classical_summary.csv``, ``metrics_<stage>_<setting>.json`` (the search proposers) and
its ``params.yaml`` (the stated final budget and the rows' budget labels).

    python -m evonav.report.snapshot_table docs/results/laptop-h20 [--params FILE]

Writes ``main_table.csv`` / ``.md`` / ``.tex``, ``per_h.csv``, ``main_table_bars.png`` and
``metrics_table_main.json`` into the folder (the names the snapshot gives the stage's files).
The claims block of the folder's README is :mod:`evonav.report.claims` (``python -m
evonav.report.claims <folder>``), which reads the same tidy files and ``episodes.csv.gz``.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any, Mapping, Sequence

import pandas as pd
import yaml

from evonav.report import proposer_reading as pr
from evonav.report import table_main as tm
from evonav.report.claims import snapshot_tidy
from evonav.runrecord import write_json


def snapshot_proposers(folder: Path) -> dict[str, list[str]]:
    """``{method: proposer labels}`` from the folder's ``metrics_<stage>_<setting>.json``."""
    return pr.proposers_from(lambda stage: sorted(Path(folder).glob(f"metrics_{stage}_*.json")))


def build(folder: str | Path, params: Mapping[str, Any]) -> dict[str, Any]:
    """Write the table files into ``folder``; returns their paths and the headline metrics."""
    folder = Path(folder)
    files = snapshot_tidy(folder)
    if not files:
        raise FileNotFoundError(f"{folder}: no tidy_*.csv to build the main table from")
    cpath = folder / "classical_summary.csv"
    classical = pd.read_csv(cpath) if cpath.is_file() else None
    out = {"csv": folder / "main_table.csv", "md": folder / "main_table.md",
           "tex": folder / "main_table.tex", "per_h": folder / "per_h.csv",
           "figure": folder / "main_table_bars.png", "metrics": folder / "metrics_table_main.json"}

    def source(s: Any) -> Any:
        # sources name the snapshot's own files (the classical rows cite the stage's path)
        return s if not isinstance(s, str) else s.replace(str(folder) + "/", "").replace(
            tm.CLASSICAL_SUMMARY, "classical_summary.csv")

    _, _, metrics = tm.write_table(tm.load_tidy(files), classical, params, out,
                                   note=pr.table_note(snapshot_proposers(folder)), source=source)
    metrics["built_from"] = "snapshot"
    write_json(out["metrics"], metrics)
    return {"files": {k: str(v) for k, v in out.items()}, "metrics": metrics}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("--params", type=Path, default=None,
                    help="params file (default: the folder's params.yaml)")
    a = ap.parse_args(argv)
    params = yaml.safe_load((a.params or a.folder / "params.yaml").read_text())
    res = build(a.folder, params)
    print(f"{a.folder}: main table from {len(snapshot_tidy(a.folder))} tidy files; "
          f"{len(res['files'])} files written")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = ["snapshot_proposers", "build", "main"]
