"""Stage ``stage3``: full refinement of Stage II's candidates (params ``stage3``, ``eval``,
``sim``, ``llm``, ``seed``; ``search`` and the ``stage2`` schedule for the search-budget check,
:func:`evonav.search.budget.check_evonav`), the final ranking R3, and the best reward with its trained policy and
evaluation, per setting (DVC ``foreach``).

``best/`` is the hand-over to the final-evaluation protocol (``final_evonav``): ``reward.py``
and ``meta.json`` (id, digest, score). Its ``evaluation.json`` and the ``best_*`` metrics are the
**selection score**: measured on the ``stage3`` manifest with the search's own training seeds, so
they are not the table's numbers (those come from ``final_evonav``). An untrained policy of the
same architecture on the same scenarios is kept as the floor of that selection score."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any

from evonav.runrecord import write_json
from evonav.search.refine import RefineConfig, RefineSearch
from evonav.search.budget import check_evonav
from evonav.search.stage3 import config_from_params
from evonav.stages._common import with_setting
from evonav.stages._refine import run_refine_stage

#: What Stage III's own numbers are (they pick the winner; the table does not use them).
SELECTION_LABEL = "selection score: stage3 manifest, search training seeds"


def untrained_summary(cfg: RefineConfig, folder: Path) -> dict[str, Any]:
    """Evaluate a freshly initialised policy (no learning) on the stage's scenarios at
    ``human_nums[0]``; returns its summary row."""
    from evonav.rl.evaluate import SB3RobotPolicy, evaluate_model
    from evonav.rl.policies import get_policy_config, wrap_env_for_policy
    from evonav.rl.train import build_model, default_env_factory, get_algo_config, resolve_sim_config
    from evonav.sim.manifest import make_manifest

    sim = resolve_sim_config(cfg.sim or None)
    algo, pol = get_algo_config(cfg.algo), get_policy_config(cfg.policy)
    env = wrap_env_for_policy(default_env_factory(sim, algo.num_envs, "crowdnav", 0), pol)
    model = build_model(algo, pol, env, seed=int(cfg.train_seeds[0]))
    seeds = make_manifest(cfg.stage, cfg.eval_episodes).seeds
    _, summary = evaluate_model(SB3RobotPolicy(model, pol, name="untrained"), seeds, sim,
                                human_nums=[cfg.human_nums[0]], batch_size=cfg.eval_batch_size,
                                torch_threads=cfg.torch_threads)
    env.close()
    folder.mkdir(parents=True, exist_ok=True)
    summary.to_csv(folder / "untrained_summary.csv", index=False)
    return summary.iloc[0].to_dict()


#: Largest trained model copied into ``best/`` (the training worker's file-size cap).
MODEL_MAX_BYTES = 2 << 30


def _copy_model(train: dict[str, Any], out: Path) -> bool:
    """Copy one training's ``model.zip`` into ``out``. The training worker wrote it, so it is
    read as untrusted data (:func:`evonav.untrusted.copy_under`): only ``model.zip`` directly in
    the training's own run folder (``outdir``, set by the host), a regular file, no link
    followed; a ``model_path`` anywhere else is ignored."""
    from evonav.untrusted import copy_under

    outdir, mp = train.get("outdir"), train.get("model_path")
    if not outdir or not mp or os.path.normpath(str(mp)) != os.path.join(
            os.path.normpath(str(outdir)), "model.zip"):
        return False
    try:
        copy_under(str(outdir), "model.zip", out / f"model_seed{int(train['seed'])}.zip",
                   MODEL_MAX_BYTES)
    except (OSError, KeyError, TypeError, ValueError):
        return False
    return True


def _after(cfg: RefineConfig):
    def after(search: RefineSearch, final, ranking, run) -> dict[str, Any]:
        out = search.outdir / "best"
        out.mkdir(parents=True, exist_ok=True)
        best = final[0]
        (out / "reward.py").write_text(best.source)
        write_json(out / "meta.json", {
            "id": best.id, "digest": hashlib.sha256(best.source.encode()).hexdigest()[:16],
            "score": best.metrics, "score_kind": SELECTION_LABEL,
            "selection_score": best.extra.get("score"),
            "setting": (cfg.sim or {}).get("setting", "random")})
        for t in best.extra.get("train", []):
            _copy_model(t, out)
        write_json(out / "evaluation.json", {"id": best.id, "kind": SELECTION_LABEL,
                                             "metrics": best.metrics,
                                             "selection_score": best.extra.get("score"),
                                             "per_h": best.extra.get("per_h")})
        unt = untrained_summary(cfg, out)
        run.log("untrained SR=%.3f vs best SR=%s", unt["SR"], (best.metrics or {}).get("SR"))
        return {"best_metrics_are": SELECTION_LABEL, "untrained_SR": float(unt["SR"]), "untrained_CR": float(unt["CR"]),
                "best_beats_untrained_SR": bool((best.metrics or {}).get("SR", 0) > unt["SR"])}
    return after


def run(params: dict[str, Any], outdir: str | os.PathLike, setting: str | None = None
        ) -> dict[str, Any]:
    """Stage III in ``setting`` (DVC ``foreach``; None = the first of ``settings``)."""
    params = with_setting(params, setting)
    schedule = check_evonav(params)  # EvoNav within the search budget (search.budget: equal)
    budget = schedule.to_dict() if schedule else None
    s = params["stage3"]
    cfg = config_from_params(params)
    return run_refine_stage(params, outdir, stage="stage3", config=cfg,
                            input_path=Path(s.get("input", "out/stage2/population.json")),
                            population=s.get("population"), budget=budget, after=_after(cfg))
