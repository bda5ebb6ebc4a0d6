"""Stage ``cost``: the paper's cost table (tab:cost_simple) from the recorded accounting of every
search and final-evaluation stage (params ``cost``, ``settings``). Code:
:mod:`evonav.report.cost`, :mod:`evonav.report.cost_budget` (the search budget: params
``search``, ``stage1``-``stage3``, ``eureka``, ``card`` give the schedules of both readings),
:mod:`evonav.report.cost_render`. Writes ``cost.csv`` (long: one row per setting x method x part x
quantity, with the file each number came from and the paper's value where it has one),
``cost.md``, ``cost.tex``, ``cost.png``/``cost.pdf`` and ``metrics.json``."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from evonav.report import cost as rc
from evonav.report import cost_render as cr
from evonav.runrecord import start_run, write_json


def run(params: dict[str, Any], outdir: str | os.PathLike, root: str | os.PathLike = "."
        ) -> dict[str, Any]:
    g = params.get("cost") or {}
    prices = rc.Prices.from_params(g.get("prices"))
    settings = list(g.get("settings") or params.get("settings") or ["random"])
    paper_path = Path(g.get("paper_values") or rc.PAPER_VALUES)
    outdir = Path(outdir)
    with start_run(outdir, stage="cost", params=params) as r:
        long = rc.build_long(root, settings, prices, rc.load_paper_values(paper_path), params)
        files = {"csv": outdir / "cost.csv", "md": outdir / "cost.md", "tex": outdir / "cost.tex",
                 "figure": outdir / "cost.png", "metrics": outdir / "metrics.json"}
        long.to_csv(files["csv"], index=False)
        preset = str(params.get("preset", "?"))
        files["md"].write_text(cr.to_markdown(long, prices, preset))
        files["tex"].write_text(cr.to_latex(long))
        cr.plot(long, files["figure"])
        metrics = {"preset": preset, **rc.headline(long)}
        write_json(files["metrics"], metrics)
        r.extra["missing"] = metrics["missing"]
        r.log("missing parts: %s", metrics["missing"])
    return {"files": {k: str(v) for k, v in files.items()}, "metrics": metrics,
            "table": cr.wide_text(long), "savings": cr.savings_text(long)}
