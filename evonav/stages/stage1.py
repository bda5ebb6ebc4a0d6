"""Stage ``stage1``: EvoNav Stage I on the collected dataset (params ``stage1``, ``llm``, ``seed``).

The search hands on only valid, scored candidates. When fewer remain than Stage II takes
(``stage2.population``), the stage fails with a message saying why (``stage1.on_few_valid: fail``,
the default) or hands on the valid ones and records the shortfall (``continue``).

The output folder is persistent (DVC ``persist: true``): a killed run resumes from its last
finished generation. A folder made with other settings or another dataset is cleared first.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from evonav.data.dataset import TrajectoryDataset
from evonav.llm.factory import make_proposer
from evonav.report.figures import plot_convergence
from evonav.report.proposer_reading import proposer_reading
from evonav.rewards.builtin import CROWDNAV_REWARD_SOURCE, SEED_REWARD_SOURCE
from evonav.rewards.sandbox import SandboxLimits, SandboxPool
from evonav.runrecord import start_run, write_json
from evonav.search.evaluate1 import DatasetEvaluator
from evonav.search.population import Individual
from evonav.search.score1 import RulesConfig, explain
from evonav.search.stage1 import Stage1Config, Stage1Search
from evonav.stages._common import fingerprint, prepare_persistent_folder, with_setting
from evonav.stages._errors import StageError
from evonav.stages._reach import require_llm_server

SEARCH_KEYS = ("population", "generations", "elites", "mutation", "crossover", "restart",
               "max_repairs")


class Stage1HandoffError(StageError):
    """Stage I found fewer valid candidates than the next stage needs (the message says why)."""


def reference_scores(evaluator: DatasetEvaluator) -> dict[str, Any]:
    """Score1 of the seed and the CrowdNav++ reward on the same dataset (report anchors)."""
    refs = [Individual(id=name, generation=-1, source=src, func_name="compute_reward",
                       operation="initial")
            for name, src in (("seed", SEED_REWARD_SOURCE), ("crowdnav", CROWDNAV_REWARD_SOURCE))]
    evaluator(refs)
    return {i.id: (i.score if not i.failed else None) for i in refs}


def dataset_dir(params: dict[str, Any]) -> Path:
    """Stage I's dataset folder for ``params['setting']`` (``stage1.dataset``)."""
    s1 = params["stage1"]
    return Path(s1.get("dataset", "data/trajectories/{setting}").format(setting=params["setting"]))


def load_dataset(params: dict[str, Any]) -> TrajectoryDataset:
    """Stage I's dataset for ``params['setting']``, cut to ``stage1.scenarios`` when set."""
    ds = TrajectoryDataset.load(dataset_dir(params), params["setting"])
    n = params["stage1"].get("scenarios")
    return ds.subset(int(n)) if n else ds


def sandbox_limits(params: dict[str, Any]) -> SandboxLimits:
    """The sandbox limits of Stage I's candidate runs: ``sandbox``, overridden by
    ``stage1.sandbox``."""
    s1 = params["stage1"]
    return SandboxLimits(**{**(params.get("sandbox") or {}), **(s1.get("sandbox") or {})})


def run(params: dict[str, Any], outdir: str | os.PathLike, setting: str | None = None
        ) -> dict[str, Any]:
    """Stage I in ``setting`` (DVC ``foreach``; None = the first of ``settings``)."""
    params = with_setting(params, setting)
    s1 = params["stage1"]
    outdir = Path(outdir)
    setting = params["setting"]
    with start_run(outdir, stage="stage1", params=params) as r:
        require_llm_server(params, "stage1")  # a dead server refuses here, before any work
        fp = fingerprint(params, ("stage1", "llm", "seed"),
                         [dataset_dir(params) / f"{setting}.meta.json"])
        prepare_persistent_folder(outdir, fp, r.log)
        ds = load_dataset(params)
        cfg = Stage1Config(seed=int(params.get("seed", 0)),
                           **{k: s1[k] for k in SEARCH_KEYS if k in s1})
        r.seeds["search"] = cfg.seed
        rules = RulesConfig.from_dict(s1.get("rules"))
        proposer = make_proposer(params, outdir)
        if hasattr(proposer, "set_fitness_note"):  # the LLM learns what Score1 rewards
            proposer.set_fitness_note(explain(rules))
        with SandboxPool(int(s1.get("workers", 2)), sandbox_limits(params)) as pool:
            evaluator = DatasetEvaluator(ds, pool, rules, s1.get("budget_s"))
            refs = reference_scores(evaluator)
            r.log("reference Score1: %s", refs)
            search = Stage1Search(cfg, proposer, evaluator, SEED_REWARD_SOURCE, outdir, log=r.log)
            final = search.run()
            r.extra["sandbox"] = pool.protections()
        needed = int(params.get("stage2", {}).get("population") or 1)
        on_few = str(s1.get("on_few_valid", "fail"))
        if on_few not in ("fail", "continue"):
            raise ValueError(f"stage1.on_few_valid must be 'fail' or 'continue', got {on_few!r}")
        problem = search.handoff_problem(needed)
        metrics = search.write_outputs(final, handoff=problem is None or on_few == "continue")
        metrics.update({"handoff_needed": needed, "handoff_short": problem is not None,
                        "on_few_valid": on_few})
        for g in metrics["generations_without_valid"]:
            r.log("generation %d had no valid candidate (fell back to earlier valid ones)", g)
        metrics.update({"seed_score1": refs["seed"], "crowdnav_score1": refs["crowdnav"],
                        "proposer": getattr(proposer, "name", "?"), "setting": setting,
                        "proposer_reading": proposer_reading(getattr(proposer, "name", None)),
                        "offline_library": getattr(proposer, "library", None),
                        "dataset_frames": ds.num_frames()})
        plot_convergence(search.convergence(), outdir / "convergence.png",
                         title=f"Stage I ({metrics['proposer']}, {setting})")
        write_json(outdir / "metrics.json", metrics)
        r.extra["metrics"] = metrics
        if problem is not None:
            if on_few == "fail":
                raise Stage1HandoffError(problem)
            r.log("handing on fewer candidates than stage2 takes (on_few_valid: continue):\n%s",
                  problem)
    return metrics
