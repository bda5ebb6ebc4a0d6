"""The final-evaluation protocol: how every learned row of the main table is made.

Given a method (a reward -- built-in name or code file -- and a policy family), for every setting
and every *fresh* training seed:

1. train a policy from scratch under the Stage III training recipe (algorithm, K3 env-steps,
   training crowd size), through :func:`evonav.rl.workers.run_trainings` (the confined training
   path), in the row's setting;
2. evaluate it deterministically on the held-out ``test`` manifest (E episodes,
   :func:`evonav.sim.manifest.make_manifest`), at every H of ``human_nums``, in the same setting.

Results: :func:`run_protocol` returns the tidy table (one row per method x setting x H x training
seed: metrics, reward digest, recipe, preset, run folder); :func:`summarize_protocol` gives
mean, sample std over seeds (the paper's ± convention) and a 95 % t-interval (scipy.stats).

Cache: a run is identified by :func:`run_key` = hash of (reward digest, policy config, recipe,
setting, seed, budget, evaluation, code digest of ``evonav/{sim,rl,rewards}``). Its training is
checkpointed by ``run_trainings`` under ``cache_dir/checkpoints`` and its evaluation stored in
``cache_dir/<key>/eval/``; a run whose key is cached is neither trained nor evaluated again (also
across stages), and a killed stage resumes with the finished trainings and evaluations. The code
digest means an edit to the simulator, RL or reward code retrains everything (correct, if slow).

A training that fails (e.g. a reward that crashes) keeps its row with ``ok = False`` and the
worst metric tuple (:func:`evonav.rl.evaluate.failed_metrics`), so failures count against the
method rather than vanish from its mean.

Which failures are cached: those the *candidate* caused are kept like successes, since
retraining would fail the same way (its code raised, did not load, returned a wrong type, NaN
or a huge value, ran one reward call past its budget, or the training ran out of its memory
allowance -- the limits are part of the key). Failures of the *infrastructure* are not: a run
whose cached failure :func:`evonav.rl.workers.infrastructure_failure` flags (kind ``"crash"``:
the worker died or left no readable result; ``"internal"``: the worker failed with a builtin
reward or its confinement was refused; ``"timeout"`` of the whole training's wall clock, which
machine load decides and ``timeout_s`` is not in the key) is trained and evaluated again on the
next call, both its ``eval.json`` and its training checkpoint being ignored. A run that fails
that way every time costs one retraining per call, never a loop.

Parts: the methods, the config from params, the run plan and its cache keys are in
:mod:`evonav.rl.protocol_plan` (its names are importable from here); this module trains,
evaluates, caches, publishes and summarizes the runs.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import pandas as pd

from evonav.rl.protocol_plan import CODE_PACKAGES  # noqa: F401 - importable from here (old path)
from evonav.rl.protocol_plan import (Method, ProtocolConfig, Run, code_digest, config_from_params,
                                     methods_from_params, plan, run_key, search_seeds)
from evonav.rl.protocol_plan import sim_overrides as _sim

#: Metrics of the main table (SR CR TR fractions, NT s, PL m, ITR percent, SD m).
METRICS = ("SR", "CR", "TR", "NT", "PL", "ITR", "SD")


def _train(cfg: ProtocolConfig, runs: Sequence[Run], log: Callable[[str], None]) -> dict[str, Any]:
    from evonav.rl.precision import bf16_applies
    from evonav.rl.workers import TrainTask, infrastructure_failure, run_trainings

    tasks = [TrainTask(task_id=r.task_id, reward={**r.reward, "limits": dict(cfg.limits) or None},
                       algo=cfg.algo, policy=r.method.policy,
                       sim=_sim(cfg, r.setting, cfg.train_human_num),
                       steps=cfg.steps_for(r.method),
                       seed=r.seed, outdir=str(r.folder / "train"), device=cfg.device,
                       flat_obs=bool(cfg.flat_obs),
                       bf16=bool(cfg.bf16) and bf16_applies(r.method.policy),
                       crowd=cfg.train_crowd)
             for r in runs]
    if tasks:
        log(f"final_eval: {len(tasks)} trainings to run or resume ({cfg.workers} workers)")
    return run_trainings(tasks, max_workers=cfg.workers,
                         checkpoint_dir=Path(cfg.cache_dir) / "checkpoints",
                         limits=dict(cfg.limits) or None, timeout_s=cfg.timeout_s,
                         torch_threads=cfg.torch_threads,
                         retry_failed=infrastructure_failure,
                         on_result=lambda t, res: log(f"  trained {t.task_id}: ok={res.ok} "
                                                      f"{res.wall_s:.0f} s"))


def _evaluate(cfg: ProtocolConfig, run: Run, res: Any) -> dict[str, Any]:
    """Evaluate one trained run on the test manifest; store and return its record."""
    from evonav.rl.evaluate import evaluate_model, failed_metrics, load_policy
    from evonav.sim.config import SimConfig
    from evonav.sim.manifest import make_manifest
    from evonav.sim.metrics import summarize

    ev = run.folder / "eval"
    ev.mkdir(parents=True, exist_ok=True)
    per_h: dict[str, dict[str, float]] = {}
    if res.ok:
        from evonav.rl.train import resolve_device

        pol = load_policy(res.model_path, run.method.policy, name=run.method.key,
                          device=resolve_device(cfg.device))
        sim = SimConfig.from_dict(_sim(cfg, run.setting))
        episodes, _ = evaluate_model(pol, make_manifest("test", cfg.episodes), sim,
                                     human_nums=list(cfg.human_nums),
                                     batch_size=cfg.eval_batch_size,
                                     torch_threads=cfg.torch_threads,
                                     extra_columns={"train_seed": run.seed,
                                                    "method": run.method.key})
        episodes.to_csv(ev / "episodes.csv", index=False)
        for _, row in summarize(episodes).iterrows():
            per_h[str(int(row["H"]))] = {m: _num(row[m]) for m in METRICS + ("episodes",)}
    else:
        bad = failed_metrics()
        per_h = {str(h): {**{m: _num(bad[m]) for m in METRICS}, "episodes": 0}
                 for h in cfg.human_nums}
    rec = {"key": run.key, "ok": bool(res.ok), "per_h": per_h, "train": res.to_dict(),
           "failure": res.failure}
    from evonav.runrecord import write_json

    write_json(ev / "eval.json", rec)
    return rec


def _num(v: Any) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return None if math.isnan(f) else f


def _cached(run: Run) -> dict[str, Any] | None:
    """The stored record of ``run``; None when absent, corrupt, of another key, or a failure of
    the infrastructure (retried, see the module docstring)."""
    from evonav.rl.workers import infrastructure_failure

    p = run.folder / "eval" / "eval.json"
    if not p.is_file():
        return None
    try:
        d = json.loads(p.read_text())
    except ValueError:
        return None
    if not isinstance(d, dict) or d.get("key") != run.key:
        return None
    if not d.get("ok") and infrastructure_failure(d.get("failure")):
        return None
    return d


def run_protocol(cfg: ProtocolConfig, methods: Sequence[Method], settings: Sequence[str],
                 outdir: str | Path, *, log: Callable[[str], None] = lambda m: None
                 ) -> pd.DataFrame:
    """Train (or reuse) and evaluate every run; copy each run's artifacts to
    ``outdir/runs/<method>/<setting>/seed<k>/`` and return the tidy table (also written to
    ``outdir/tidy.csv``)."""
    outdir = Path(outdir)
    runs = plan(cfg, methods, settings)
    records: dict[str, dict[str, Any]] = {}
    todo = []
    for r in runs:
        c = _cached(r)
        if c is not None:
            records[r.key] = c
        else:
            todo.append(r)
    log(f"final_eval: {len(runs)} runs, {len(runs) - len(todo)} cached")
    results = _train(cfg, todo, log)
    for r in todo:
        records[r.key] = _evaluate(cfg, r, results[r.task_id])
        log(f"  evaluated {r.task_id}")
    rows = []
    for r in runs:
        rec = records[r.key]
        folder = _publish(r, outdir)
        tr = rec["train"]
        for h in cfg.human_nums:
            m = rec["per_h"][str(h)]
            rows.append({
                "method": r.method.key, "label": r.method.label, "setting": r.setting, "H": int(h),
                "train_seed": r.seed, "ok": bool(rec["ok"]),
                **{k: (np.nan if m.get(k) is None else m[k]) for k in METRICS},
                "episodes": m.get("episodes"), "manifest": f"test[0:{cfg.episodes}]",
                "reward": r.method.reward, "reward_digest": r.digest, "policy": r.method.policy,
                "algo": json.dumps(cfg.recipe()["algo"], sort_keys=True),
                "train_steps": cfg.steps_for(r.method), "train_human_num": int(cfg.train_human_num),
                "env_steps": tr.get("env_steps"), "train_wall_s": tr.get("wall_s"),
                "train_cpu_s": tr.get("cpu_s"), "train_gpu_s": tr.get("gpu_s", 0.0),
                "precision": (tr.get("extra") or {}).get("precision", "fp32"),
                "preset": cfg.preset, "run_key": r.key,
                "run_folder": str(folder),
            })
    tidy = pd.DataFrame(rows)
    outdir.mkdir(parents=True, exist_ok=True)
    tidy.to_csv(outdir / "tidy.csv", index=False)
    return tidy


#: Run files copied into the stage's output (the model too: a laptop model is ~100 kB), with
#: the largest size accepted for each (``train/`` is written by the training worker).
PUBLISHED = ("train/train_result.json", "train/curve.csv", "train/model.zip", "eval/eval.json",
             "eval/episodes.csv")
PUBLISH_MAX_BYTES = {"train/train_result.json": 16 << 20, "train/curve.csv": 64 << 20,
                     "train/model.zip": 2 << 30, "eval/eval.json": 64 << 20,
                     "eval/episodes.csv": 1 << 30}


def _publish(run: Run, outdir: Path) -> Path:
    """Copy the run's files into ``dst``. Files of ``train/`` come from the (untrusted) worker:
    each is read through :func:`evonav.untrusted.copy_under` (no link followed, regular files
    only, size-capped); one that is refused is left out and named in ``refused.txt``."""
    from evonav.untrusted import copy_under

    dst = outdir / "runs" / run.method.key / run.setting / f"seed{run.seed}"
    dst.mkdir(parents=True, exist_ok=True)
    refused = []
    for rel in PUBLISHED:
        if not (run.folder / rel).exists() and not (run.folder / rel).is_symlink():
            continue
        try:
            copy_under(run.folder, rel, dst / Path(rel).name, PUBLISH_MAX_BYTES[rel])
        except OSError as e:
            refused.append(f"{rel}: {e}")
    if refused:
        (dst / "refused.txt").write_text("\n".join(refused) + "\n")
    elif (dst / "refused.txt").is_file():
        (dst / "refused.txt").unlink()
    return dst


def summarize_protocol(tidy: pd.DataFrame, confidence: float = 0.95) -> pd.DataFrame:
    """One row per (method, label, setting, H): ``<M>`` mean over training seeds, ``<M>_std``
    sample std (NaN with one seed), ``<M>_lo`` / ``<M>_hi`` the t-interval of the mean,
    ``n_seeds`` and ``n_failed``."""
    from scipy import stats

    out = []
    for key, g in tidy.groupby(["method", "label", "setting", "H"], sort=False):
        row: dict[str, Any] = dict(zip(("method", "label", "setting", "H"), key))
        row["n_seeds"] = int(g["train_seed"].nunique())
        row["n_failed"] = int((~g["ok"].astype(bool)).sum())
        for m in METRICS:
            v = g[m].to_numpy(dtype=float)
            v = v[np.isfinite(v)]
            mean = float(v.mean()) if v.size else math.nan
            sd = float(v.std(ddof=1)) if v.size > 1 else math.nan
            if v.size > 1 and sd > 0:
                lo, hi = stats.t.interval(confidence, v.size - 1, loc=mean, scale=sd / math.sqrt(v.size))
            else:
                lo = hi = mean if v.size > 1 else math.nan
            row.update({m: mean, f"{m}_std": sd, f"{m}_lo": float(lo), f"{m}_hi": float(hi)})
        out.append(row)
    return pd.DataFrame(out)


__all__ = ["Method", "ProtocolConfig", "Run", "METRICS", "plan", "run_key", "code_digest",
           "run_protocol", "summarize_protocol", "config_from_params", "methods_from_params",
           "search_seeds"]
