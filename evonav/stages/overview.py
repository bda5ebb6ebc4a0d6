"""Stage ``overview`` (the last stage): every table and figure of the run in one place.

Reads what the other stages wrote under ``root/out`` (nothing is recomputed; see
:mod:`evonav.report.overview`) and writes to ``outdir``:

* ``overview.md`` -- the run's preset, settings and H up front, then one section per stage
  (system, classical baselines, Stage I/II/III and the reward-design baselines per setting, the
  final evaluation, the main table, and the issue-15 analyses of ``overview.analyses``);
  a stage that has not run reads "missing (stage not run)";
* ``overview.png`` / ``.pdf`` -- the main figure (:func:`evonav.report.overview_figure.plot_overview`);
* ``sections.json`` -- the sections (title, status, text, figure paths) the notebook displays;
* ``metrics.json`` (stages present / missing), ``run.json``.

``scripts/refresh_overview_figure.py`` copies the main figure to ``docs/figures/overview.png``
(the README's figure).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from evonav.report import overview as ov
from evonav.report.overview_figure import plot_overview
from evonav.runrecord import start_run, write_json

STAGE = "overview"
DEFAULT_ANALYSES = ("ablation", "proxy_consistency", "llm_comparison", "cost", "behaviour",
                    "replication_table")


def run(params: dict[str, Any], outdir: str | os.PathLike, root: str | os.PathLike = "."
        ) -> dict[str, Any]:
    """Gather the run under ``root`` into ``outdir``; returns ``facts``, ``sections`` (dicts),
    ``files``, ``metrics``."""
    analyses = list((params.get(STAGE) or {}).get("analyses") or DEFAULT_ANALYSES)
    outdir = Path(outdir)
    with start_run(outdir, stage=STAGE, params=params) as r:
        facts, sections = ov.collect(root, params, analyses)
        files = {"md": outdir / "overview.md", "figure": outdir / "overview.png",
                 "sections": outdir / "sections.json", "metrics": outdir / "metrics.json"}
        plot_overview(root, facts, files["figure"])
        files["md"].write_text(ov.to_markdown(facts, sections, files["md"], files["figure"]))
        secs = [s.to_dict() for s in sections]
        write_json(files["sections"], {"facts": facts, "sections": secs})
        metrics = {"preset": facts["preset"], "sections": len(sections),
                   "sections_missing": sorted(s.key for s in sections if s.status != "ok"),
                   "stages_run": facts["stages_run"], "stages_failed": facts["stages_failed"]}
        write_json(files["metrics"], metrics)
        r.extra["facts"] = facts
        r.log("overview: %d sections, missing %s", len(sections), metrics["sections_missing"])
    return {"facts": facts, "sections": secs, "files": {k: str(v) for k, v in files.items()},
            "metrics": metrics}
