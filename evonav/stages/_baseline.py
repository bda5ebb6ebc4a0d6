"""The runner shared by the ``eureka`` and ``card`` DVC stages (one run per simulator setting).

Outputs in ``out/<stage>/<setting>/``: ``history.csv`` (one row per sample / iteration),
``costs.csv`` (env-steps, wall and CPU seconds per training, Stage II/III's format),
``llm_calls.csv`` and ``llm/`` (transcript, ``usage.jsonl``: tokens per call), ``iterations/``
(everything each iteration asked, got and measured), ``best/reward.py`` + ``best/meta.json`` (the
winner, for the final evaluation protocol), ``progress.png`` and ``metrics.json``.
"""

from __future__ import annotations

import copy
from dataclasses import asdict
from pathlib import Path
from typing import Any, Callable

import pandas as pd

from evonav.llm.conversation import make_chat
from evonav.report.proposer_reading import proposer_reading
from evonav.runrecord import start_run, write_json
from evonav.search import reward_design as rd
from evonav.search import no_winner
from evonav.search.budget import Schedule
from evonav.stages._common import fingerprint, prepare_persistent_folder
from evonav.stages._errors import NoValidRewardError
from evonav.stages._reach import require_llm_server

#: Keys of the method's group and of ``stage3`` that do not change results.
NEUTRAL = ("workers", "backend", "ray_address", "settings", "on_few_valid")

#: Per method, the params that give the search more tries (named in the refusal).
MORE_TRIES = {"eureka": "search.budget_env_steps with search.budget: equal, else eureka.samples, "
                        "eureka.iterations",
              "card": "card.max_tries; search.budget_env_steps with search.budget: equal, else "
                      "card.iterations"}


def default_setting(params: dict[str, Any], stage: str) -> str:
    s = params[stage].get("settings") or params.get("settings") or ["random"]
    return str(s[0])


def _result_params(params: dict[str, Any], stage: str, setting: str,
                   loop: dict[str, Any] | None = None) -> dict[str, Any]:
    """The params that decide results: less :data:`NEUTRAL`, with the loop keys the search
    budget sets (``loop``) in the method's group, so a folder made under another budget is not
    resumed (``published`` sets none: fingerprints as before the budget existed)."""
    p = copy.deepcopy(params)
    for g in (stage, "stage3"):
        for k in NEUTRAL:
            (p.get(g) or {}).pop(k, None)
    p[stage] = {**(p.get(stage) or {}), **(loop or {})}
    p["_setting"] = setting
    return p


def run_baseline(params: dict[str, Any], outdir: str | Path, *, stage: str, setting: str | None,
                 make_search: Callable[[dict[str, Any], rd.TrainingConfig, Any, Path, Any], Any],
                 summarise: Callable[[Any], dict[str, Any]],
                 schedule: Schedule | None = None) -> dict[str, Any]:
    """Run (or resume) one baseline for one setting and write the outputs listed above;
    ``schedule``: what the search budget lets it train (recorded in ``metrics.json`` under
    ``budget``, its loop keys in the fingerprint)."""
    setting = setting or default_setting(params, stage)
    on_few = no_winner.check_on_few_valid(params[stage].get("on_few_valid"), stage)
    outdir = Path(outdir)
    with start_run(outdir, stage=stage, params=params) as r:
        require_llm_server(params, stage)  # a dead server refuses here, before any training
        fp = fingerprint(_result_params(params, stage, setting, schedule.loop if schedule else None),
                         (stage, "stage3", "llm", "seed", "sim", "eval", "_setting"))
        prepare_persistent_folder(outdir, fp, r.log)
        tcfg = rd.training_config(params, stage, setting)
        r.seeds.update({"search": tcfg.seed, "train": list(tcfg.train_seeds)})
        chat = make_chat(params, outdir, stage=stage, setting=setting)
        search = make_search(params, tcfg, chat, outdir, r.log)
        best = search.run()
        hist = pd.DataFrame(search.history_rows())
        hist.to_csv(outdir / "history.csv", index=False)
        costs = pd.DataFrame(search.costs, columns=["stage", "round", "candidate", "seed",
                                                    "env_steps", "wall_s", "cpu_s", "gpu_s", "device",
                                                    "ok"])
        costs.to_csv(outdir / "costs.csv", index=False)
        calls = pd.DataFrame([{**rec.tags, "model": rec.model, "samples": rec.samples,
                               "prompt_tokens": rec.prompt_tokens,
                               "completion_tokens": rec.completion_tokens,
                               "replayed": rec.replayed, "latency_s": rec.latency_s,
                               "cost_usd": rec.cost_usd} for rec in chat.ledger.records])
        calls.to_csv(outdir / "llm_calls.csv", index=False)
        gpu = costs[costs["device"].astype(str).str.startswith("cuda")] if len(costs) else costs
        metrics: dict[str, Any] = {
            "setting": setting, "proposer": chat.name,
            "proposer_reading": proposer_reading(chat.name),
            "trainings": int(len(costs)), "failed_trainings": int((~costs["ok"].astype(bool)).sum())
            if len(costs) else 0,
            "env_steps": int(costs["env_steps"].sum()) if len(costs) else 0,
            "train_wall_s": float(costs["wall_s"].sum()) if len(costs) else 0.0,
            "train_cpu_s": float(costs["cpu_s"].sum()) if len(costs) else 0.0,
            "train_gpu_s": float(gpu["wall_s"].sum()) if len(gpu) else 0.0,
            "llm_usage": chat.ledger.totals(), "training": asdict(tcfg),
            "budget": schedule.to_dict() if schedule else None,
        }
        metrics.update(summarise(search))
        refusal = None
        if best is not None:
            no_winner.clear_record(outdir)
            rd.write_best(outdir, best["id"], best["source"], best["success"], stage=stage,
                          setting=setting, preset=params.get("preset"),
                          score_kind=metrics.get("score_kind"))
        else:  # nothing was measured: no winner to hand over; the record says why
            refusal = _no_winner(search, outdir, stage, setting, chat)
            metrics["no_valid_reward"] = str(outdir / "best" / no_winner.RECORD)
        metrics["best_id"] = best["id"] if best else None
        metrics["best_score"] = best["success"] if best else None
        metrics["on_few_valid"] = on_few
        _plot(hist, outdir / "progress.png", f"{stage} ({setting}, {chat.name})")
        write_json(outdir / "metrics.json", metrics)
        r.extra["metrics"] = metrics
        if refusal is not None:
            if on_few == "fail":
                raise NoValidRewardError(refusal)
            r.log("finishing without a winner (%s.on_few_valid: continue):\n%s", stage, refusal)
    return metrics


def _no_winner(search: Any, outdir: Path, stage: str, setting: str, chat: Any) -> str:
    """Write the no-winner record and return its message."""
    method = {"eureka": "Eureka", "card": "CARD"}.get(stage, stage)
    answers, failures = search.failures()
    store = getattr(getattr(chat, "backend", None), "store", None)
    transcript = Path(store.folder) if store is not None else outdir / "llm"
    text = no_winner.message(method, stage, answers, failures, transcript,
                             MORE_TRIES.get(stage, f"{stage}.iterations"))
    no_winner.write_record(outdir, method=method, stage=stage, setting=setting, text=text,
                           answers=answers, failures=failures, transcript=transcript)
    return text


def _plot(hist: pd.DataFrame, path: Path, title: str) -> None:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.2))
    if len(hist) and "success" in hist:
        ok = hist[hist["success"].notna()]
        ax.scatter(ok["iteration"], ok["success"], s=14, label="measured sample")
        if len(ok):
            best = ok.groupby("iteration")["success"].max().cummax()
            ax.step(best.index, best.values, where="post", color="C3", label="best so far")
        bad = hist[hist["success"].isna()]
        ax.scatter(bad["iteration"], [0.0] * len(bad), marker="x", color="grey", s=14,
                   label="not measured")
    ax.set_xlabel("iteration")
    ax.set_ylabel("success")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
