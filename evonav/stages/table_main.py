"""Stage ``table_main``: the paper's Table 1 (SF, ORCA, DS-RNN, CrowdNav++, Eureka, CARD, EvoNav x
SR CR TR NT PL ITR SD, both settings) with our held-out numbers beside the paper's
(params ``table_main``; ``final_eval`` and the recipe's ``train_steps`` for the stated final
budget and the rows' budget labels). Code: :mod:`evonav.report.table_main`. Writes ``main_table.csv`` (long:
one row per setting x method x metric, with its source files and run keys), ``main_table.md``,
``main_table.tex``, ``per_h.csv``, ``bars.png``/``bars.pdf``, ``claims.md`` (the comparison
sentences, :mod:`evonav.report.claims`: paired per-episode statistics from the runs' episode
tables) and ``metrics.json``."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import pandas as pd

from evonav.report import claims as cl
from evonav.report import proposer_reading as pr
from evonav.report import table_main as tm
from evonav.runrecord import start_run, write_json


def run(params: dict[str, Any], outdir: str | os.PathLike, root: str | os.PathLike = "."
        ) -> dict[str, Any]:
    t = params.get("table_main") or {}
    human_num = int(t.get("human_num", 20))
    paper_path = Path(t.get("paper_values") or tm.PAPER_VALUES)
    if not paper_path.is_file():
        paper_path = tm.PAPER_VALUES
    root = Path(root)
    outdir = Path(outdir)
    with start_run(outdir, stage="table_main", params=params) as r:
        tidy_files = tm.find_tidy(root)
        tidy = tm.load_tidy(tidy_files)
        cpath = root / tm.CLASSICAL_SUMMARY
        classical = pd.read_csv(cpath) if cpath.is_file() else None
        r.log("inputs: %s%s", [str(p) for p in tidy_files], f" + {cpath}" if classical is not None else "")
        files = {"csv": outdir / "main_table.csv", "md": outdir / "main_table.md",
                 "tex": outdir / "main_table.tex", "per_h": outdir / "per_h.csv",
                 "figure": outdir / "bars.png", "claims": outdir / "claims.md",
                 "metrics": outdir / "metrics.json"}
        _, wide, metrics = tm.write_table(tidy, classical, params, files,
                                          note=pr.table_note(pr.search_proposers(root)),
                                          paper=tm.load_paper_values(paper_path))
        ceps = root / "out" / "baselines_classical" / "episodes.csv"
        data = cl.load(tidy_files, cpath, root=root,
                       classical_episodes=ceps if ceps.is_file() else None)
        train_h = int((params.get("stage3") or {}).get("human_num") or human_num)
        hs = [h for h in dict.fromkeys([human_num, train_h]) if (data.rows["H"] == h).any()]
        settings = [s for s in tm.SETTINGS if (data.rows["setting"] == s).any()]
        files["claims"].write_text(cl.render(data, settings, hs))
        r.log("claims: %s statistics from %s", "paired" if data.paired else "unpaired",
              data.sources)
        write_json(files["metrics"], metrics)
        r.extra["missing_rows"] = metrics["missing_rows"]
    return {"files": {k: str(v) for k, v in files.items()}, "metrics": metrics,
            "table": wide}
