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
from evonav.stages._common import fingerprint, load_ranked_population, prepare_persistent_folder
from evonav.stages._reach import require_llm_server


def run_refine_stage(params: dict[str, Any], outdir: str | Path, *, stage: str,
                     config: RefineConfig, input_path: Path, population: int | None,
                     after: Callable[[RefineSearch, list, Any, Any], dict] | None = None,
                     budget: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run a refinement stage on the ranked candidates in ``input_path`` and write its outputs:
    ``history.csv`` (metrics per round and candidate), ``population.json`` (the stage's ranking
    with code and metrics), ``costs.csv`` (env-steps, wall and CPU seconds per training),
    ``llm/`` (transcript and token usage), figures, ``metrics.json``."""
    outdir = Path(outdir)
    with start_run(outdir, stage=stage, params=params) as r:
        require_llm_server(params, stage)  # a dead server refuses here, before any training
        fp = fingerprint(params, (stage, "llm", "seed", "sim", "eval"), [input_path])
        prepare_persistent_folder(outdir, fp, r.log)
        initial = load_ranked_population(input_path, population)
        r.seeds.update({"search": config.seed, "train": list(config.train_seeds)})
        r.extra["sandbox"] = sandbox_record(config.limits)
        proposer = make_proposer(params, outdir)
        search = RefineSearch(config, proposer, initial, outdir, log=r.log)
        final, ranking = search.run()
        hist = search.history_table()
        hist.to_csv(outdir / "history.csv", index=False)
        costs = pd.DataFrame(search.costs)
        costs.to_csv(outdir / "costs.csv", index=False)
        write_json(outdir / "population.json", {
            "ranking": [{"rank": k + 1, "id": i.id, **{m: (i.metrics or {}).get(m) for m in METRIC_KEYS}}
                        for k, i in enumerate(final)],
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
        }
        if after is not None:
            metrics.update(after(search, final, ranking, r))
        write_json(outdir / "metrics.json", metrics)
        r.extra["metrics"] = metrics
    return metrics
