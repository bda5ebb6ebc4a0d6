"""The runner shared by the final-evaluation stages (``baselines_learned``, ``final_evonav``, and
any reward-search method's stage): methods of ``final_eval.methods`` through the protocol
(:mod:`evonav.rl.protocol`).

Adding a method (e.g. Eureka's winner ``out/eureka/<setting>/best/reward.py``) takes:

1. an entry in ``final_eval.methods`` of params.yaml and every preset (Eureka and CARD are there)::

       eureka: {label: Eureka, reward: "file:out/eureka/{setting}/best/reward.py", policy: null,
                train_steps: null}

2. a stage module ``evonav/stages/final_<method>.py`` (``final_eureka`` and ``final_card`` exist)::

       from evonav.stages._final import run_final_eval

       def run(params, outdir, setting=None):
           return run_final_eval(params, outdir, stage="final_eureka", methods=["eureka"],
                                 setting=setting)

3. a notebook entry in scripts/make_notebooks.py (done for both) and a ``foreach`` block in
   dvc.yaml (commented-out blocks for both are there) plus ``out/final_<method>`` in
   ``table_main``'s deps. ``table_main`` picks the rows up from
   ``out/final_<method>/<setting>/tidy.csv`` (:data:`evonav.report.table_main.TIDY_GLOBS`); the
   row label comes from the method's ``label`` and must be one of the paper's row names.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

from evonav.rl.protocol import (
    config_from_params, methods_from_params, run_protocol, summarize_protocol,
)
from evonav.runrecord import start_run, write_json
from evonav.search import no_winner
from evonav.stages._common import with_setting
from evonav.stages._errors import NoValidRewardError, StageError


def check_winners(methods: Sequence[Any], settings: Sequence[str]) -> None:
    """Every file reward of ``methods`` exists in every setting; else the reason: the search
    that should have written it found no valid reward (its record beside the missing file), or
    it has not run."""
    for m in methods:
        if not m.reward.startswith("file:"):
            continue
        for s in settings:
            path = Path(m.reward[5:].format(setting=s))
            if path.is_file():
                continue
            rec = no_winner.record_for(path)
            if rec is not None:
                raise NoValidRewardError(
                    f"the {m.label} search found no valid reward (see {rec}); its row "
                    f"({s}) cannot be trained. Re-run that search with a model that writes "
                    f"valid reward code, or leave the row out.")
            raise StageError(f"method {m.key} ({s}): no reward file {path}; run the search "
                             f"stage that writes it first")


def run_final_eval(params: dict[str, Any], outdir: str | Path, *, stage: str,
                   methods: Sequence[str], setting: str | None = None) -> dict[str, Any]:
    """Run ``methods`` through the protocol in ``setting`` (None = every one of ``settings``)
    and write ``tidy.csv`` (one row per method x setting x H x training seed), ``summary.csv``
    (mean, std, 95 % interval over seeds), ``runs/`` (each run's training and evaluation
    files), ``metrics.json``."""
    settings = [setting] if setting else list(params.get("settings") or ["random"])
    if setting:
        params = with_setting(params, setting)
    cfg = config_from_params(params)  # typed config, built once here
    ms = methods_from_params(params, methods)
    check_winners(ms, settings)
    outdir = Path(outdir)
    with start_run(outdir, stage=stage, params=params) as r:
        r.seeds.update({"train": list(cfg.train_seeds), "search_train": list(cfg.search_seeds),
                        "manifest": {"purpose": "test", "n": cfg.episodes}})
        tidy = run_protocol(cfg, ms, settings, outdir, log=r.log)
        summary = summarize_protocol(tidy)
        summary.to_csv(outdir / "summary.csv", index=False)
        metrics: dict[str, Any] = {}
        for _, row in summary.iterrows():
            if int(row["H"]) == max(cfg.human_nums):
                for m in ("SR", "CR", "TR"):
                    metrics[f"{row['method']}.{row['setting']}.{m}"] = row[m]
        metrics["train_wall_s"] = float(tidy.drop_duplicates("run_key")["train_wall_s"].sum())
        write_json(outdir / "metrics.json", metrics)
        r.extra["metrics"] = metrics
    return {"outdir": str(outdir), "tidy": str(outdir / "tidy.csv"),
            "summary": str(outdir / "summary.csv"), "metrics": metrics}
