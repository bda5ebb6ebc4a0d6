"""Stage ``replication_table``: every ``replication`` entry's spread over search seeds beside the
main table's spread over training seeds (params ``replication``, ``final_eval``,
``table_main.human_num``). Code: :mod:`evonav.report.replication`. Writes ``replication_table.csv``
(one row per method x rate), ``replication_table.md``, ``replication_table.png`` and
``metrics.json`` (the overview's convention for an analysis stage)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from evonav.report import replication as rr
from evonav.runrecord import start_run, write_json
from evonav.stages.replication import config_from_params


def run(params: dict[str, Any], outdir: str | os.PathLike, root: str | os.PathLike = "."
        ) -> dict[str, Any]:
    methods = list((params.get("replication") or {}).get("methods") or rr.LABELS)
    cfgs = [config_from_params(params, m) for m in methods]  # typed, checked at the door
    setting, h = cfgs[0].setting, cfgs[0].human_num
    root, outdir = Path(root), Path(outdir)
    with start_run(outdir, stage="replication_table", params=params) as r:
        paths = [root / "out" / "replication" / m / "replication.csv" for m in methods]
        rep = rr.load_replication(paths)
        main = rr.main_rows(root, methods, setting, h)
        r.log("inputs: %s", [str(p) for p in paths if p.is_file()])
        table = rr.build_table(rep, main, methods)
        files = {"csv": outdir / "replication_table.csv", "md": outdir / "replication_table.md",
                 "figure": outdir / "replication_table.png", "metrics": outdir / "metrics.json"}
        table.to_csv(files["csv"], index=False)
        eps = (params.get("final_eval") or {}).get("episodes")
        files["md"].write_text(rr.to_markdown(table, setting, h,
                                              {"train_seed": cfgs[0].train_seed, "episodes": eps}))
        rr.plot(rep, main, methods, files["figure"])
        sr = table[table["metric"] == "SR"]
        metrics = {f"{row['method']}.{k}": (None if row[k] != row[k] else float(row[k]))
                   for _, row in sr.iterrows()
                   for k in ("search_mean", "search_std", "train_mean", "train_std")}
        metrics.update({"setting": setting, "H": h})
        write_json(files["metrics"], metrics)
        r.extra["metrics"] = metrics
    return {"files": {k: str(v) for k, v in files.items()}, "metrics": metrics,
            "table": table}
