"""Default training and evaluation of a refinement round (Stages II/III): the TrainTasks of a
round, parallel training through :func:`evonav.rl.workers.run_trainings`, and evaluation of the
trained models on the stage's seed manifest. :class:`evonav.search.refine.RefineSearch` uses
them unless a test injects others."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

import pandas as pd

from evonav.runrecord import write_json
from evonav.search.population import Individual

if TYPE_CHECKING:  # pragma: no cover
    from evonav.search.refine import RefineConfig

#: The metric tuple handed to the proposer (paper: M(r) = (SR, NT, PL, ITR, SD), plus CR, TR).
METRIC_KEYS = ("SR", "CR", "TR", "NT", "PL", "ITR", "SD")


# ---------------------------------------------------------------------- default train / evaluate
def training_tasks(cfg: RefineConfig, pop: Sequence[Individual], round_dir: Path) -> list:
    """The TrainTasks of one round: one per (candidate, training seed)."""
    from evonav.rl.workers import TrainTask

    sim = {**cfg.sim, "human_num": int(cfg.human_nums[0])}
    return [TrainTask(task_id=f"{ind.id}-seed{s}",
                      reward={"kind": "candidate", "name": ind.id, "source": ind.source,
                              "limits": cfg.limits or None},
                      algo=cfg.algo, policy=cfg.policy, sim=sim,
                      steps=int(cfg.train_steps), seed=int(s),
                      outdir=str(round_dir / ind.id / f"seed{s}"), device=cfg.device,
                      flat_obs=bool(cfg.flat_obs), bf16=cfg.train_bf16, crowd=cfg.crowd)
            for ind in pop for s in cfg.train_seeds]


def default_train(cfg: RefineConfig, pop: Sequence[Individual], round_dir: Path,
                  checkpoint_dir: Path) -> dict[str, list]:
    """Train the round in parallel worker processes; ``{candidate id: [TrainResult per seed]}``.

    A checkpointed failure of the machinery (a crashed worker, or the training's wall-clock
    ``timeout_s``, which machine load decides) trains again; one the candidate caused is reused."""
    from evonav.rl.workers import infrastructure_failure, run_trainings

    tasks = training_tasks(cfg, pop, round_dir)
    res = run_trainings(tasks, backend=cfg.backend, max_workers=cfg.workers,
                        checkpoint_dir=checkpoint_dir, limits=cfg.limits or None,
                        timeout_s=cfg.timeout_s, torch_threads=cfg.torch_threads,
                        ray_address=cfg.ray_address, ray_num_cpus=cfg.ray_num_cpus,
                        retry_failed=infrastructure_failure)
    out: dict[str, list] = {i.id: [] for i in pop}
    for t in tasks:
        out[t.task_id.rsplit("-seed", 1)[0]].append(res[t.task_id])
    return out


def default_evaluate(cfg: RefineConfig, ind: Individual, runs: Sequence[Any], folder: Path
                     ) -> tuple[dict[str, float], list[dict[str, Any]]]:
    """Evaluate every trained model of ``ind`` on the stage's manifest; return the metric tuple
    (mean across training seeds, at ``human_nums[0]``) and the per-H summary rows. Cached in
    ``folder/eval.json`` (keyed by the models' paths and the config's evaluation settings); the
    per-episode table is ``folder/episodes.csv``.

    With a short horizon and ``outcome_horizon: full`` (Stage II's default) every episode is
    played to the full length once (:func:`evonav.rl.horizon.evaluate_short_full`): the table is
    the T_short view plus ``cut`` / ``outcome_full`` / ``steps_full``, SR / CR / TR / NT count
    the full-length outcomes, PL / ITR / SD the first T_short steps, and the metrics gain
    ``CUT``, the share of episodes still running at T_short."""
    from evonav.rl.evaluate import evaluate_model, load_policy, seed_mean_std
    from evonav.rl.horizon import cut_share, evaluate_short_full, outcome_view
    from evonav.rl.train import resolve_device, resolve_sim_config
    from evonav.sim.manifest import make_manifest

    cache = folder / "eval.json"
    key = {"config": cfg.eval_fingerprint(), "models": [r.model_path for r in runs]}
    if cache.exists():
        d = json.loads(cache.read_text())
        if d.get("key") == key:
            return d["metrics"], d["per_h"]
    sim = resolve_sim_config(cfg.sim or None)
    seeds = make_manifest(cfg.stage, cfg.eval_episodes).seeds
    frames = []
    for r in runs:
        pol = load_policy(r.model_path, cfg.policy, name=ind.id, device=resolve_device(cfg.device))
        extra = {"train_seed": r.seed, "candidate": ind.id}
        if cfg.full_outcomes:
            ep = evaluate_short_full(pol, seeds, sim, horizon_steps=int(cfg.horizon_steps),
                                     human_nums=list(cfg.human_nums),
                                     batch_size=cfg.eval_batch_size,
                                     torch_threads=cfg.torch_threads, extra_columns=extra)
        else:
            ep, _ = evaluate_model(pol, seeds, sim, human_nums=list(cfg.human_nums),
                                   horizon_steps=cfg.horizon_steps,
                                   batch_size=cfg.eval_batch_size,
                                   torch_threads=cfg.torch_threads, extra_columns=extra)
        frames.append(ep)
    episodes = pd.concat(frames, ignore_index=True)
    folder.mkdir(parents=True, exist_ok=True)
    episodes.to_csv(folder / "episodes.csv", index=False)
    table = seed_mean_std(outcome_view(episodes))
    if cfg.full_outcomes:
        table["CUT"] = [cut_share(episodes, int(h)) for h in table["H"]]
    per_h = json.loads(table.to_json(orient="records"))
    main = table[table["H"] == cfg.human_nums[0]].iloc[0]
    metrics = {k: (None if pd.isna(main[k]) else float(main[k])) for k in METRIC_KEYS}
    if cfg.full_outcomes:
        metrics["CUT"] = float(main["CUT"])
    write_json(cache, {"key": key, "metrics": metrics, "per_h": per_h})
    return metrics, per_h
