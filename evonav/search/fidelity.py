"""Measure fixed reward code at a refinement stage's fidelity, without refining it (the proxy
consistency analysis): the same training tasks and evaluation as one round of Stage II or III
(:func:`evonav.search.refine_rl.training_tasks` / ``default_train`` / ``default_evaluate``: confined
trainings through :func:`evonav.rl.workers.run_trainings`, deterministic evaluation on the stage's
own seed manifest), with the budget (K env-steps, E episodes, training seeds) given here.

A candidate's outcome is ``q = SR - CR`` (fractions, in [-1, 1]) at the stage's training crowd size,
the quality the refinement's lineages compare (:func:`evonav.search.lineage.quality`); its
per-seed values give the std over training seeds. A candidate whose trainings all fail gets the
protocol's worst metric tuple (:func:`evonav.rl.evaluate.failed_metrics`, q = -1) and ``ok = False``.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import pandas as pd

from evonav.search.lineage import quality
from evonav.search.population import Individual
from evonav.search.refine import RefineConfig
from evonav.search.refine_rl import METRIC_KEYS, default_evaluate, default_train


def fidelity_config(params: Mapping[str, Any], stage: str, *, train_steps: int,
                    train_seeds: Sequence[int], eval_episodes: int,
                    workers: int | None = None) -> RefineConfig:
    """The ``stage`` ("stage2" | "stage3") recipe of params (algo, policy, training crowd size,
    horizon, sim, sandbox limits, device, timeout) with this budget, one round, evaluated at the
    training crowd size only."""
    from evonav.search.stage2 import config_from_params as c2
    from evonav.search.stage3 import config_from_params as c3

    if stage not in ("stage2", "stage3"):
        raise ValueError(f"fidelity stage must be 'stage2' or 'stage3', got {stage!r}")
    base = (c2 if stage == "stage2" else c3)(params)
    seeds = tuple(int(s) for s in train_seeds)
    if len(seeds) < 1 or len(set(seeds)) != len(seeds):
        raise ValueError(f"{stage} fidelity: train_seeds must be distinct and non-empty, got {list(seeds)}")
    return dataclasses.replace(base, rounds=1, train_steps=int(train_steps), train_seeds=seeds,
                               eval_episodes=int(eval_episodes), human_nums=(base.human_nums[0],),
                               workers=int(workers or base.workers))


def per_seed_q(episodes_csv: Path, human_num: int) -> dict[int, float]:
    """``{training seed: SR - CR}`` from an evaluation's ``episodes.csv`` (empty if absent), with
    the full-length outcomes where the table has them (``outcome_full``: a short-horizon
    evaluation with ``outcome_horizon: full``)."""
    if not Path(episodes_csv).is_file():
        return {}
    ep = pd.read_csv(episodes_csv)
    if "H" in ep.columns:
        ep = ep[ep["H"] == human_num]
    if "outcome_full" in ep.columns:
        return {int(s): float((g["outcome_full"] == "success").mean()
                              - (g["outcome_full"] == "collision").mean())
                for s, g in ep.groupby("train_seed")}
    return {int(s): float(g["success"].astype(bool).mean() - g["collision"].astype(bool).mean())
            for s, g in ep.groupby("train_seed")}


def manifest_label(cfg: RefineConfig) -> str:
    """How a measurement names its evaluation, e.g. ``stage2[0:50] horizon 100, outcomes at full
    length``."""
    return (f"{cfg.stage}[0:{cfg.eval_episodes}]"
            + (f" horizon {cfg.horizon_steps}" if cfg.horizon_steps else "")
            + (", outcomes at full length" if cfg.full_outcomes else ""))


def measure(cfg: RefineConfig, pop: Sequence[Individual], folder: str | Path, *,
            train: Callable | None = None, evaluate: Callable | None = None,
            log: Callable[[str], None] = lambda m: None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Train and evaluate every candidate of ``pop`` unchanged at ``cfg``'s fidelity.

    Trainings go to ``folder/runs/<id>/seed<k>`` with checkpoints in ``folder/checkpoints`` (a
    rerun with the same tasks trains nothing); evaluations are cached in ``folder/runs/<id>/``.
    Returns ``(measurements, costs)``: one row per candidate (id, digest, Score1, metrics, q,
    q_std over seeds, seeds, manifest, folder, ok, failure) and one row per training."""
    from evonav.rl.evaluate import failed_metrics

    train, evaluate = train or default_train, evaluate or default_evaluate
    folder = Path(folder)
    runs_dir = folder / "runs"
    log(f"{cfg.stage} fidelity: {len(pop)} candidates x {len(cfg.train_seeds)} seeds, "
        f"K={cfg.train_steps}, E={cfg.eval_episodes}")
    results = train(cfg, list(pop), runs_dir, folder / "checkpoints")
    h = int(cfg.human_nums[0])
    rows, costs = [], []
    for ind in pop:
        res = results[ind.id]
        for r in res:
            costs.append({"fidelity": cfg.stage, "candidate": ind.id, "seed": r.seed,
                          "env_steps": r.env_steps, "wall_s": r.wall_s, "cpu_s": r.cpu_s,
                          "gpu_s": getattr(r, "gpu_s", 0.0), "ok": r.ok})
        ok = [r for r in res if r.ok]
        if ok:
            metrics, _ = evaluate(cfg, ind, ok, runs_dir / ind.id)
            qs = per_seed_q(runs_dir / ind.id / "episodes.csv", h)
        else:
            metrics, qs = failed_metrics(), {}
        q = quality(metrics)
        qv = np.array(list(qs.values()), float)
        failure = None if ok else (res[0].failure or {}).get("message", "training failed") if res else "no run"
        rows.append({"fidelity": cfg.stage, "candidate": ind.id, "digest": ind.digest,
                     "score1": ind.score, **{m: metrics.get(m) for m in METRIC_KEYS},
                     "q": q, "q_std": float(qv.std(ddof=1)) if qv.size > 1 else math.nan,
                     "q_seeds": ";".join(f"{s}:{v:.4f}" for s, v in sorted(qs.items())),
                     "seeds_ok": len(ok), "seeds": ",".join(str(s) for s in cfg.train_seeds),
                     "train_steps": cfg.train_steps, "H": h,
                     "manifest": manifest_label(cfg),
                     "ok": bool(ok), "failure": failure, "folder": str(runs_dir / ind.id)})
        log(f"  {cfg.stage} {ind.id}: q={q:.3f} ({len(ok)}/{len(res)} trainings ok)")
    return pd.DataFrame(rows), pd.DataFrame(costs)


def measure_stored(cfg: RefineConfig, pop: Sequence[Individual], store: Any,
                   runs_root: str | Path, *, reuse: Sequence[Any] = (),
                   train: Callable | None = None, evaluate: Callable | None = None,
                   log: Callable[[str], None] = lambda m: None
                   ) -> tuple[pd.DataFrame, pd.DataFrame]:
    """:func:`measure` through the outcome store (:mod:`evonav.search.outcome_store`): a
    (reward code, recipe, training seed) already in ``store`` or in one of the read-only
    ``reuse`` stores is read, not trained again (whatever the reward was called there); the
    rest is trained and evaluated by :func:`~evonav.search.outcome_store.measure_per_seed` and
    written to ``store``. Same tables as :func:`measure`; a candidate's metrics are the means of
    its seeds' stored SR, CR, TR, NT (other metric columns are NaN: the store keeps these), q the
    mean of its seeds' q; ``costs`` has one row per (candidate, seed) with the stored training
    cost and ``reused`` = the row was measured before this call (its cost was paid then)."""
    from evonav.search.outcome_store import measure_per_seed, recipe_key

    rkey = recipe_key(cfg)
    stores = (store, *reuse)

    def where(digest: str, seed: int):
        return next((st for st in stores if st.has(rkey, digest, seed)), None)

    before = {(i.digest, int(s)) for i in pop for s in cfg.train_seeds if where(i.digest, s)}
    log(f"{cfg.stage} fidelity (recipe {rkey}): {len(pop)} candidates x "
        f"{len(cfg.train_seeds)} seeds, K={cfg.train_steps}, E={cfg.eval_episodes}; "
        f"{len(before)} of {len(pop) * len(cfg.train_seeds)} trainings already stored")
    todo = {i.id: i.source for i in pop
            if any((i.digest, int(s)) not in before for s in cfg.train_seeds)}
    if todo:
        measure_per_seed(cfg, todo, store, runs_root, fidelity=cfg.stage, train=train,
                         evaluate=evaluate, reuse=reuse, log=log)
    h = int(cfg.human_nums[0])
    rows, costs = [], []
    for ind in pop:
        per, roots = [], set()
        for s in cfg.train_seeds:
            st = where(ind.digest, s)
            if st is None:  # an infrastructure failure: not stored, trained again next time
                continue
            row = st.get(rkey, ind.digest, s)
            per.append(row)
            roots.add(str(st.root))
            costs.append({"fidelity": cfg.stage, "candidate": ind.id, "seed": int(s),
                          "env_steps": int(row["env_steps"]), "wall_s": float(row["train_wall_s"]),
                          "cpu_s": float(row["train_cpu_s"]), "gpu_s": 0.0,
                          "ok": bool(row["ok"]), "reused": (ind.digest, int(s)) in before,
                          "store": str(st.root)})
        ok = [r for r in per if r["ok"]]
        mean = {m: float(np.mean([float(r[m]) for r in per])) if per else math.nan
                for m in ("SR", "CR", "TR", "NT", "q")}
        qv = np.array([float(r["q"]) for r in per], float)
        failure = None if ok else (per[0]["failure"] if per else "no stored training")
        rows.append({"fidelity": cfg.stage, "candidate": ind.id, "digest": ind.digest,
                     "score1": ind.score, **{m: mean.get(m, math.nan) for m in METRIC_KEYS},
                     "q": mean["q"] if per else -1.0,
                     "q_std": float(qv.std(ddof=1)) if qv.size > 1 else math.nan,
                     "q_seeds": ";".join(f"{int(r['seed'])}:{float(r['q']):.4f}" for r in per),
                     "seeds_ok": len(ok), "seeds": ",".join(str(s) for s in cfg.train_seeds),
                     "train_steps": cfg.train_steps, "H": h,
                     "manifest": manifest_label(cfg),
                     "ok": bool(ok), "failure": failure,
                     "folder": ";".join(sorted(roots)) + f" ({rkey}/{ind.digest}-s*.json)"})
        log(f"  {cfg.stage} {ind.id}: q={rows[-1]['q']:.3f} ({len(ok)}/{len(per)} trainings ok)")
    return pd.DataFrame(rows), pd.DataFrame(costs)


__all__ = ["fidelity_config", "manifest_label", "measure", "measure_stored", "per_seed_q"]
