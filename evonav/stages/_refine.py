"""The runner shared by the ``stage2`` and ``stage3`` DVC stages."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

import pandas as pd

from evonav.llm.factory import make_proposer
from evonav.report.figures import plot_learning_curves, plot_round_metrics
from evonav.report.proposer_reading import proposer_reading
from evonav.rewards.confine import sandbox_record
from evonav.runrecord import start_run, write_json
from evonav.search.refine import METRIC_KEYS, RefineConfig, RefineSearch, is_measured
from evonav.search.uncertainty import ranking_rows, selection_report
from evonav.stages._common import fingerprint, load_ranked_population, prepare_persistent_folder
from evonav.stages._reach import require_llm_server


def run_refine_stage(params: dict[str, Any], outdir: str | Path, *, stage: str,
                     config: RefineConfig, input_path: Path, population: int | None,
                     after: Callable[[RefineSearch, list, Any, Any], dict] | None = None,
                     budget: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run a refinement stage on the ranked candidates in ``input_path`` and write its outputs:
    ``history.csv`` (metrics per round and candidate, keep decisions), ``population.json`` (the
    stage's ranking with code, metrics and each candidate's selection score with its standard
    error and interval, :func:`evonav.search.uncertainty.ranking_rows`), ``costs.csv``
    (env-steps, wall and CPU seconds per training), ``llm/`` (transcript and token usage),
    figures, ``metrics.json`` (with ``selection``: what this stage took of its input's ranking,
    with the input's uncertainty, :func:`evonav.search.uncertainty.selection_report`).

    The stage fingerprint holds the stage group with its keep rule resolved
    (:meth:`RefineConfig.rule_params`): a params file that omits ``keep_rule`` fingerprints as
    the default it runs with, and changing the rule starts the stage afresh."""
    outdir = Path(outdir)
    with start_run(outdir, stage=stage, params=params) as r:
        require_llm_server(params, stage)  # a dead server refuses here, before any training
        resolved = {**params, stage: {**params[stage], **config.rule_params()}}
        fp = fingerprint(resolved, (stage, "llm", "seed", "sim", "eval"), [input_path])
        prepare_persistent_folder(outdir, fp, r.log)
        initial = load_ranked_population(input_path, population)
        selection = _selection(input_path, population, config)
        if selection is not None:
            r.log(f"{stage} takes {len(initial)} of its input: {selection['note']}")
        r.seeds.update({"search": config.seed, "train": list(config.train_seeds)})
        r.extra["sandbox"] = sandbox_record(config.limits)
        r.extra["keep_rule"] = config.rule_params()
        proposer = make_proposer(params, outdir)
        search = RefineSearch(config, proposer, initial, outdir, log=r.log)
        final, ranking = search.run()
        hist = search.history_table()
        hist.to_csv(outdir / "history.csv", index=False)
        costs = pd.DataFrame(search.costs)
        costs.to_csv(outdir / "costs.csv", index=False)
        n, ns, sd = (config.eval_episodes * len(config.train_seeds), len(config.train_seeds),
                     config.keep_seed_sd)
        rows = ranking_rows(final, METRIC_KEYS, n, ns, sd)
        write_json(outdir / "population.json", {
            "ranking": rows, "keep_rule": config.rule_params(),
            "ranking_fallback": bool(ranking.fallback), "ranking_reason": ranking.reason,
            "candidates": [i.to_dict() for i in final if is_measured(i)],
            "failed": [i.to_dict() for i in final if not is_measured(i)]})
        plot_round_metrics(hist, outdir / "round_metrics.png", title=f"{stage}: metrics per round")
        plot_learning_curves(search.rounds[-1], outdir / "learning_curves.png",
                             title=f"{stage}: last round")
        usage = getattr(getattr(proposer, "ledger", None), "totals", lambda: {})()
        best = final[0]
        metrics = {
            "best_id": best.id, **{f"best_{m}": (best.metrics or {}).get(m) for m in METRIC_KEYS},
            "rounds": config.rounds, "candidates": len(initial),
            "failed_trainings": int((~costs["ok"]).sum()) if len(costs) else 0,
            "env_steps": int(costs["env_steps"].sum()) if len(costs) else 0,
            "train_wall_s": float(costs["wall_s"].sum()) if len(costs) else 0.0,
            "train_cpu_s": float(costs["cpu_s"].sum()) if len(costs) else 0.0,
            "train_gpu_s": float(costs["gpu_s"].sum()) if len(costs) and "gpu_s" in costs else 0.0,
            "llm_usage": usage, "proposer": getattr(proposer, "name", "?"),
            "proposer_reading": proposer_reading(getattr(proposer, "name", None)),
            "offline_library": getattr(proposer, "library", None),
            "ranking_fallback": bool(ranking.fallback), "budget": budget,
            "keep_rule": config.rule_params(),
            **{f"best_{c}": rows[0].get(c) for c in ("q", "q_se", "q_lo", "q_hi", "vs_next")},
            **_edit_counts(hist),
            "cut_share_mean": (float(hist["CUT"].dropna().mean())
                               if "CUT" in hist and hist["CUT"].notna().any() else None),
            "selection": selection,
        }
        if after is not None:
            metrics.update(after(search, final, ranking, r))
        write_json(outdir / "metrics.json", metrics)
        r.extra["metrics"] = metrics
    return metrics


def _edit_counts(hist: pd.DataFrame) -> dict[str, int]:
    """How many edits (versions of round >= 1) the keep rule kept and how many it did not."""
    if not len(hist) or "kept" not in hist:
        return {"kept_edits": 0, "rejected_edits": 0}
    edits = hist[hist["round"] > 0]
    kept = edits["kept"].fillna(False).astype(bool)
    return {"kept_edits": int(kept.sum()), "rejected_edits": int((~kept).sum())}


def _selection(input_path: Path, population: int | None, config: RefineConfig
               ) -> dict[str, Any] | None:
    """:func:`evonav.search.uncertainty.selection_report` of the input ranking this stage takes
    its first ``population`` from (None: the input ranks by Score1 only, Stage I)."""
    import json

    from evonav.search.population import Individual

    d = json.loads(Path(input_path).read_text())
    ranking = d.get("ranking") or []
    if not ranking or not any("q" in row for row in ranking):
        return None
    k = int(population) if population else len(ranking)
    cands = [Individual.from_dict(c) for c in d.get("candidates", [])]
    prev = d.get("keep_rule") or {}
    return selection_report(ranking, cands, k, z=float(prev.get("keep_z", config.keep_z)))
