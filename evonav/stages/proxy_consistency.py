"""Stage ``proxy_consistency``: does the cheap fidelity rank reward code like the expensive one?
(paper Sec. 4.4 "Proxy Consistency Validation"; appendix: rho_12, rho_23 > 0.5 expected). One run
per setting (DVC ``foreach``).

*Unrefined* (the hypothesis proper: the same code at every fidelity): the top
``proxy_consistency.finalists`` candidates of R1 (``stage2.input``, Stage I's ranking with Score1)
are each trained and evaluated, unchanged, at Stage II fidelity (the stage2 recipe: algo, policy,
training crowd, horizon T_short; budget ``proxy_consistency.stage2``) and at Stage III fidelity
(the stage3 recipe, full-length episodes; budget ``proxy_consistency.stage3``), through the
refinement stages' own training and evaluation code (:mod:`evonav.search.fidelity`). Evaluation
is on each stage's own *selection* manifest (``stage2`` / ``stage3`` seeds): this analysis tests
the search's proxies, it is not a table row (those use the held-out ``test`` manifest).

*As refined* (no extra training): each Stage II lineage's best q against the Score1 of the
Stage I candidate it started from, and each Stage III lineage's best q against the Stage II q of
the R2 candidate it started from (``out/stage2/<s>/``, ``out/stage3/<s>/``).

*Fixed sets* (``select: fidelity_set | extended_set``): instead of R1, the 16 / 32 rewards of
:mod:`evonav.search.reward_set` (spread over Score1 and behaviour, from the seed's band down to
random genomes), scored here by Stage I's Score1 (its dataset, scenarios, rules and sandbox) and
measured at both fidelities the same way. With ``proxy_consistency.store`` set, every training
goes through the outcome store (:func:`evonav.search.fidelity.measure_stored`): rows already in
it, or in a read-only ``reuse`` store (the fidelity sweep's committed ground truth), are read
instead of trained again.

Outcome at Stages II/III: ``q = SR - CR`` (fractions) at the stage's training crowd size -- the
scalar the refinement's lineages compare (the stage's own ranking R2/R3 is the proposer's, which
gives no score to correlate). Statistics: :mod:`evonav.report.proxy`. Trainings are cached in
``proxy_consistency.cache_dir`` (outside the DVC outs), so changing an analysis param (top_k,
bootstrap) recomputes the statistics without training again.

Outputs: ``proxy_consistency.csv`` (pairs: every x, y with its source), ``measurements.csv`` (one
row per candidate x fidelity: metrics, q, per-seed q, run folder, manifest), ``costs.csv``,
``proxy_consistency_stats.csv``, ``.md``, ``.tex``, ``proxy_consistency.png``/``.pdf``,
``metrics.json``."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import pandas as pd

from evonav.report import proxy as px
from evonav.runrecord import start_run, write_json
from evonav.search import reward_set as _reward_set
from evonav.search.fidelity import fidelity_config, measure
from evonav.stages._common import load_ranked_population, with_setting

#: The search stages' folders whose lineages give the "as refined" statistics.
REFINED_DIRS = ("out/stage2/{setting}", "out/stage3/{setting}")
MANIFEST_NOTE = ("evaluated on each stage's own selection manifest (stage2 / stage3 seeds of "
                 "evonav.sim.manifest), not on the held-out test manifest")


def select_finalists(r1: list, n: int, how: str = "top") -> list:
    """The candidates of R1 (best first) to measure: ``top`` = the first n (the Stage I
    finalists, as specified); ``spread`` = n candidates at evenly spaced ranks from the best to the
    worst (Score1 often saturates at the top of R1: every finalist tied, rho12 undefined; spread
    tests whether Score1 predicts Stage II across its range)."""
    import numpy as np

    if how == "top":
        return r1[:n]
    if how == "spread":
        idx = sorted({int(round(i)) for i in np.linspace(0, len(r1) - 1, min(n, len(r1)))})
        return [r1[i] for i in idx]
    raise ValueError(f"proxy_consistency.select must be 'top' or 'spread', got {how!r}")


#: ``select`` values that measure a fixed reward set instead of R1.
FIXED_SETS = tuple(_reward_set.FIXED_SETS)


def fixed_set_candidates(params: dict[str, Any], which: str, log: Any = lambda *a: None) -> list:
    """The rewards of a fixed set (:mod:`evonav.search.reward_set`) as Individuals scored by
    Stage I's Score1 in ``params['setting']`` (stage1's dataset, scenarios, rules, sandbox),
    best first (a reward that fails in the sandbox keeps no score and goes last)."""
    from evonav.rewards.sandbox import SandboxPool
    from evonav.search.evaluate1 import DatasetEvaluator
    from evonav.search.population import Individual
    from evonav.search.score1 import RulesConfig
    from evonav.stages.stage1 import load_dataset, sandbox_limits

    rewards = _reward_set.named_set(which)
    s1 = params["stage1"]
    pop = [Individual(id=name.replace("+", "_"), generation=0, source=src,
                      func_name="compute_reward", operation="initial")
           for name, src in rewards.items()]
    with SandboxPool(int(s1.get("workers", 2)), sandbox_limits(params)) as pool:
        DatasetEvaluator(load_dataset(params), pool, RulesConfig.from_dict(s1.get("rules")),
                         s1.get("budget_s"))(pop)
    for i in pop:
        if i.failed:
            log("fixed set %s: %s failed Stage I's evaluation: %s", which, i.id, i.failure)
    return sorted(pop, key=lambda i: (i.score is None, -(i.score or 0.0)))


def _configs(params: dict[str, Any]) -> tuple[Any, Any]:
    pc = params["proxy_consistency"]
    out = []
    for stage in ("stage2", "stage3"):
        b = pc[stage]
        out.append(fidelity_config(params, stage, train_steps=int(b["train_steps"]),
                                   train_seeds=b["train_seeds"],
                                   eval_episodes=int(b["eval_episodes"]),
                                   workers=pc.get("workers")))
    return out[0], out[1]


def run(params: dict[str, Any], outdir: str | os.PathLike, setting: str | None = None,
        *, train: Any = None, evaluate: Any = None) -> dict[str, Any]:
    """``train`` / ``evaluate``: injectable for tests (default: the refinement stages' own)."""
    params = with_setting(params, setting)
    setting = params["setting"]
    pc = params["proxy_consistency"]
    n = int(pc["finalists"])
    top_k = int(pc.get("top_k", 3))
    cfg2, cfg3 = _configs(params)  # typed configs, built once here
    for c in (cfg2, cfg3):
        if len(c.train_seeds) < 2:
            raise ValueError(f"proxy_consistency.{c.stage}.train_seeds: at least 2 seeds needed "
                             f"(std over seeds), got {list(c.train_seeds)}")
    r1_path = Path(params["stage2"]["input"])
    cache = Path(pc.get("cache_dir") or "runs/proxy_consistency") / setting
    outdir = Path(outdir)
    with start_run(outdir, stage="proxy_consistency", params=params) as r:
        r.seeds.update({"stage2_fidelity": list(cfg2.train_seeds),
                        "stage3_fidelity": list(cfg3.train_seeds),
                        "manifest": {"stage2": cfg2.eval_episodes, "stage3": cfg3.eval_episodes},
                        "bootstrap": int(params.get("seed", 0))})
        how = str(pc.get("select", "top"))
        if how in FIXED_SETS:
            finalists = [i for i in fixed_set_candidates(params, how, r.log) if not i.failed]
            source = f"evonav.search.reward_set:{how}"
        else:
            source = str(r1_path)
            finalists = select_finalists(load_ranked_population(r1_path), n, how)
            if len(finalists) < n:
                r.log("only %d candidates in %s (finalists %d)", len(finalists), r1_path, n)
        if pc.get("store"):
            from evonav.search.fidelity import measure_stored
            from evonav.search.outcome_store import OutcomeStore

            store = OutcomeStore(pc["store"])
            reuse = [OutcomeStore(x) for x in (pc.get("reuse") or [])]
            m2, c2 = measure_stored(cfg2, finalists, store, cache / "runs", reuse=reuse,
                                    train=train, evaluate=evaluate, log=r.log)
            m3, c3 = measure_stored(cfg3, finalists, store, cache / "runs", reuse=reuse,
                                    train=train, evaluate=evaluate, log=r.log)
        else:
            m2, c2 = measure(cfg2, finalists, cache / "stage2", train=train, evaluate=evaluate,
                             log=r.log)
            m3, c3 = measure(cfg3, finalists, cache / "stage3", train=train, evaluate=evaluate,
                             log=r.log)
        meas = pd.concat([m2, m3], ignore_index=True)
        costs = pd.concat([c2, c3], ignore_index=True)
        pairs = px.unrefined_pairs(m2, m3, source)
        d2, d3 = (Path(d.format(setting=setting)) for d in REFINED_DIRS)
        refined, notes = px.as_refined_pairs(r1_path, d2, d3)
        for note in notes:
            r.log("as refined: %s", note)
        pairs = pd.concat([pairs, refined], ignore_index=True)
        stats = px.consistency_stats(pairs, top_k=top_k, n_resamples=int(pc.get("bootstrap", 2000)),
                                     seed=int(params.get("seed", 0)))
        files = {"csv": outdir / "proxy_consistency.csv", "stats": outdir / "proxy_consistency_stats.csv",
                 "measurements": outdir / "measurements.csv", "costs": outdir / "costs.csv",
                 "md": outdir / "proxy_consistency.md", "tex": outdir / "proxy_consistency.tex",
                 "figure": outdir / "proxy_consistency.png", "metrics": outdir / "metrics.json"}
        pairs.to_csv(files["csv"], index=False)
        stats.to_csv(files["stats"], index=False)
        meas.to_csv(files["measurements"], index=False)
        costs.to_csv(files["costs"], index=False)
        what = {"top": "top of R1", "spread": "evenly spaced ranks of R1",
                "fidelity_set": "the fidelity set of evonav.search.reward_set, Score1 here",
                "extended_set": "the extended set of evonav.search.reward_set, Score1 here"}[how]
        intro = (f"Proxy consistency ({setting}): {len(finalists)} candidates ({what}), "
                 f"unrefined, at Stage II fidelity (K={cfg2.train_steps}, E={cfg2.eval_episodes}, "
                 f"seeds {list(cfg2.train_seeds)}) and Stage III fidelity (K={cfg3.train_steps}, "
                 f"E={cfg3.eval_episodes}, seeds {list(cfg3.train_seeds)}); outcome q = SR - CR at "
                 f"H = {cfg2.human_nums[0]} / {cfg3.human_nums[0]}, {MANIFEST_NOTE}. 'as refined': "
                 f"the lineages of out/stage2, out/stage3 (no extra training). top-k: fraction of "
                 f"the cheaper fidelity's top k that are in the expensive one's top k (chance = k/n). "
                 f"Paper (appendix): rho12, rho23 > 0.5 expected.")
        wide = px.stats_wide(stats)
        files["md"].write_text(px.to_markdown(wide, intro) + "".join(f"\n- note: {x}" for x in notes))
        files["tex"].write_text(px.to_latex(stats, top_k))
        px.plot_distributions(pairs, files["figure"], title=f"proxy consistency — {setting}")
        metrics = px.headline(stats)
        metrics.update({"finalists": len(finalists), "select": how,
                        "finalists_distinct_score1": len({round(float(i.score), 12) for i in finalists
                                                          if i.score is not None}),
                        "trainings": int(len(costs)),
                        "reused_trainings": int(costs["reused"].sum())
                        if "reused" in costs.columns and len(costs) else 0,
                        "failed_trainings": int((~costs["ok"].astype(bool)).sum()) if len(costs) else 0,
                        "env_steps": int(costs["env_steps"].sum()) if len(costs) else 0,
                        "train_wall_s": float(costs["wall_s"].sum()) if len(costs) else 0.0,
                        "manifest": MANIFEST_NOTE})
        write_json(files["metrics"], metrics)
        r.extra["metrics"] = metrics
    return {"files": {k: str(v) for k, v in files.items()}, "metrics": metrics, "table": wide}


__all__ = ["run", "select_finalists", "fixed_set_candidates", "FIXED_SETS", "REFINED_DIRS",
           "MANIFEST_NOTE"]
