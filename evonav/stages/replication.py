"""Stage ``replication``: search-level replication of one reward-design method (DVC ``foreach``
over ``replication.methods``; one entry per method, so each runs alone).

The main table's rows are one search per method, retrained with several fresh training seeds: its
spread is over training seeds only. This stage runs the method's whole search again with other
**search seeds** (``replication.search_seeds``) in one setting, and retrains each winner through
the final-evaluation protocol (:mod:`evonav.rl.protocol`; held-out ``test`` manifest, E =
``final_eval.episodes``) with **one** training seed (``replication.train_seed``, null = the first
of ``final_eval.train_seeds``): the spread over search seeds is the point.

What a search seed changes: the top-level ``seed`` (the proposer's draws and the search
operators) and every search stage's training seeds, shifted by ``seed_stride`` x the search seed
(``stage2.train_seeds`` and ``stage3.train_seeds``, which Eureka and CARD inherit). Everything else
(dataset, budgets, recipe) is the main search's. Search seed 0 with stride 0 is the main table's
search.

Per method:

- ``evonav``: Stage I, II and III (:mod:`evonav.stages.stage1` / ``stage2`` / ``stage3``) in
  ``runs/seed<s>/stage<k>/``; the winner is ``stage3/best/reward.py``.
- ``eureka`` / ``card``: the stage module in ``runs/seed<s>/<method>/``; the winner is its
  ``best/reward.py``.

Every search folder is persistent (a killed run resumes from its finished work) and the final
trainings sit in the shared run cache (``final_eval.cache_dir``). ``replication.concurrent_searches``
runs that many searches side by side, each in a spawned process with its share of the search
groups' ``workers`` (null = :func:`evonav.search.concurrency.auto_concurrency`: 2 for CARD on 2 workers, which trains one
candidate at a time and would leave a core idle; 1 for EvoNav and Eureka, which fill their
workers). A search's results do not depend on it; a search process that dies ends the pool, so
the searches beside it become failed rows too, and a rerun resumes them. A search that finds no valid
reward, or fails, is a row with its reason; the other seeds still run and the table is written;
the stage then refuses (:class:`~evonav.stages._errors.NoValidRewardError`) when any seed found no
valid reward.

Outputs in the stage folder: ``replication.csv`` (one row per search seed: status, winner id and
digest, search env-steps and CPU seconds, training seed, the final metrics at
``replication.human_num``), ``final/`` (the protocol's ``tidy.csv`` and run files),
``metrics.json``. The table beside the main table's spread over training seeds is the
``replication_table`` stage (:mod:`evonav.report.replication`).
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

import pandas as pd

from evonav.rl.protocol import Method, methods_from_params, run_protocol, search_seeds
from evonav.rl.protocol import config_from_params as protocol_config
from evonav.runrecord import start_run, write_json
from evonav.search.budget import METHOD_STAGES  # the methods replicated, their search stages
from evonav.search.concurrency import concurrency, split_workers
from evonav.stages._common import with_setting
from evonav.stages._errors import NoValidRewardError
from evonav.stages.stage1 import Stage1HandoffError


#: Status of a seed whose search found no valid reward.
NO_VALID = "no valid reward"

#: Metrics copied from the protocol into ``replication.csv`` (fractions; NT s, PL m).
ROW_METRICS = ("SR", "CR", "TR", "NT", "PL", "ITR", "SD")


@dataclass(frozen=True)
class ReplicationConfig:
    """The ``replication`` group for one method, resolved.

    method: one of :data:`METHOD_STAGES`; setting: simulator setting of every search; search_seeds:
    the top-level ``seed`` of each search; seed_stride: search seed s trains its search candidates
    with seeds ``t + seed_stride * s``; train_seed: the final training seed of every winner;
    human_num: H of ``replication.csv`` (one of ``final_eval.human_nums``); concurrent: searches
    run side by side (each in its own process, the machine's training workers split between them;
    see :func:`evonav.search.concurrency.auto_concurrency`)."""

    method: str
    setting: str
    search_seeds: tuple[int, ...]
    seed_stride: int
    train_seed: int
    human_num: int
    concurrent: int = 1

    def __post_init__(self) -> None:
        if self.method not in METHOD_STAGES:
            raise ValueError(f"replication: method must be one of {tuple(METHOD_STAGES)}, got "
                             f"{self.method!r}")
        if not self.search_seeds or len(set(self.search_seeds)) != len(self.search_seeds):
            raise ValueError(f"replication.search_seeds must be distinct and not empty, got "
                             f"{list(self.search_seeds)}")
        if self.seed_stride < 0:
            raise ValueError(f"replication.seed_stride must be >= 0, got {self.seed_stride}")
        if self.concurrent < 1:
            raise ValueError(f"replication.concurrent_searches must be >= 1, got {self.concurrent}")


def config_from_params(params: Mapping[str, Any], method: str) -> ReplicationConfig:
    """The typed config of ``method``'s entry (built once, at the stage's door)."""
    g = dict(params.get("replication") or {})
    methods = list(g.get("methods") or METHOD_STAGES)
    if method not in methods:
        raise ValueError(f"replication: {method!r} is not in replication.methods {methods}")
    setting = g.get("setting") or (params.get("settings") or ["random"])[0]
    fe = params["final_eval"]
    train_seed = g.get("train_seed")
    train_seed = int(fe["train_seeds"][0] if train_seed is None else train_seed)
    h = g.get("human_num") or (params.get("table_main") or {}).get("human_num", 20)
    seeds = tuple(int(s) for s in g.get("search_seeds") or ())
    cfg = ReplicationConfig(method=method, setting=str(setting), search_seeds=seeds,
                            seed_stride=int(g.get("seed_stride", 100)), train_seed=train_seed,
                            human_num=int(h), concurrent=concurrency(params, method, len(seeds)))
    hs = [int(x) for x in (fe.get("human_nums") or params["stage3"].get("human_nums") or [])]
    if hs and cfg.human_num not in hs:
        raise ValueError(f"replication.human_num {cfg.human_num} must be one of the evaluated H "
                         f"(final_eval.human_nums {hs})")
    return cfg


def search_params(params: Mapping[str, Any], cfg: ReplicationConfig, seed: int,
                  rundir: Path) -> dict[str, Any]:
    """``params`` of search seed ``seed``: the top-level ``seed``, shifted search training seeds,
    the stages' inputs in ``rundir`` (set for the setting by
    :func:`evonav.stages._common.with_setting`), and with ``cfg.concurrent`` > 1 each search
    group's ``workers`` divided between the concurrent searches (at least 1)."""
    p = split_workers(params, cfg.concurrent)
    p["seed"] = int(seed)
    for g in ("stage2", "stage3", "eureka", "card"):
        grp = p.get(g)
        if isinstance(grp, dict) and grp.get("train_seeds") is not None:
            grp["train_seeds"] = [int(t) + cfg.seed_stride * int(seed) for t in grp["train_seeds"]]
    p["stage2"] = {**p["stage2"], "input": str(rundir / "stage1" / "population.json")}
    p["stage3"] = {**p["stage3"], "input": str(rundir / "stage2" / "population.json")}
    return with_setting(p, cfg.setting)


def _stage_module(name: str) -> Any:
    from evonav.stages import card, eureka, stage1, stage2, stage3

    return {"stage1": stage1, "stage2": stage2, "stage3": stage3, "eureka": eureka,
            "card": card}[name]


def winner_path(rundir: Path, method: str) -> Path:
    """The winner's reward file of one search (written by the search's last stage)."""
    return rundir / METHOD_STAGES[method][-1] / "best" / "reward.py"


def search_cost(rundir: Path, method: str) -> dict[str, float]:
    """Env-steps and training CPU seconds one search spent (its stages' ``metrics.json``)."""
    steps = cpu = 0.0
    for st in METHOD_STAGES[method]:
        p = rundir / st / "metrics.json"
        m = json.loads(p.read_text()) if p.is_file() else {}
        steps += float(m.get("env_steps") or 0)
        cpu += float(m.get("train_cpu_s") or 0.0)
    return {"search_env_steps": int(steps), "search_train_cpu_s": cpu}


def _search(params: Mapping[str, Any], cfg: ReplicationConfig, seed: int, rundir: Path,
            log: Callable[[str], None]) -> dict[str, Any]:
    """Run (or resume) one search; the row's status fields and, when it found one, the winner."""
    p = search_params(params, cfg, seed, rundir)
    try:
        for st in METHOD_STAGES[cfg.method]:
            log(f"{cfg.method} search seed {seed}: {st}")
            _stage_module(st).run(p, rundir / st, setting=cfg.setting)
    except (Stage1HandoffError, NoValidRewardError) as e:
        rundir.mkdir(parents=True, exist_ok=True)
        (rundir / "refusal.txt").write_text(str(e) + "\n")
        log(f"search seed {seed}: no valid reward: {e}")
        return {"status": NO_VALID, "reason": f"see {rundir / 'refusal.txt'}"}
    except Exception as e:  # a failed search is a row; the other seeds go on
        first = str(e).splitlines()[0][:300] if str(e) else ""
        log(f"search seed {seed}: failed: {type(e).__name__}: {first}")
        return {"status": "failed", "reason": f"search failed: {type(e).__name__}: {first}"}
    w = winner_path(rundir, cfg.method)
    if not w.is_file():
        return {"status": NO_VALID, "reason": f"the search wrote no winner ({w})"}
    meta_p = w.parent / "meta.json"
    meta = json.loads(meta_p.read_text()) if meta_p.is_file() else {}
    return {"status": "ok", "reason": "", "winner": str(w), "winner_id": meta.get("id"),
            "winner_digest": hashlib.sha256(w.read_bytes()).hexdigest()[:16]}


def _search_job(params: Mapping[str, Any], cfg: ReplicationConfig, seed: int,
                rundir: Path) -> dict[str, Any]:
    """One search in a process of its own (``cfg.concurrent`` > 1): logs to
    ``rundir/search.log`` and stderr; returns the row fields :func:`_search` returns."""
    import sys

    rundir.mkdir(parents=True, exist_ok=True)
    with open(rundir / "search.log", "a") as f:
        def log(msg: str) -> None:
            line = f"[search seed {seed}] {msg}"
            print(line, file=sys.stderr, flush=True)
            f.write(line + "\n")
            f.flush()

        return _search(params, cfg, seed, rundir, log)


def _executor(n: int) -> Any:
    """The pool the concurrent searches run in (a seam for tests): ``n`` spawned processes, so
    each search has its own interpreter, training-worker pool and progress line."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(max_workers=n, mp_context=mp.get_context("spawn"))


def _run_searches(params: Mapping[str, Any], cfg: ReplicationConfig, outdir: Path,
                  log: Callable[[str], None]) -> list[dict[str, Any]]:
    """Every search seed's row, in seed order: one after another, or ``cfg.concurrent`` side by
    side. A search process that dies is a failed row like a search that raises."""
    def row(s: int, fields: Mapping[str, Any]) -> dict[str, Any]:
        rundir = outdir / "runs" / f"seed{s}"
        return {"method": cfg.method, "setting": cfg.setting, "search_seed": int(s), **fields,
                **search_cost(rundir, cfg.method)}

    if cfg.concurrent == 1:
        return [row(s, _search(params, cfg, s, outdir / "runs" / f"seed{s}", log))
                for s in cfg.search_seeds]
    log(f"{cfg.method}: {len(cfg.search_seeds)} searches, {cfg.concurrent} side by side "
        f"(logs in {outdir / 'runs'}/seed<s>/search.log)")
    fields: dict[int, dict[str, Any]] = {}
    with _executor(cfg.concurrent) as pool:
        futs = {pool.submit(_search_job, params, cfg, s, outdir / "runs" / f"seed{s}"): s
                for s in cfg.search_seeds}
        for fut, s in futs.items():
            try:
                fields[s] = fut.result()
            except Exception as e:  # the search process died (killed, out of memory, ...)
                first = str(e).splitlines()[0][:300] if str(e) else ""
                fields[s] = {"status": "failed",
                             "reason": f"search process failed: {type(e).__name__}: {first}"}
            log(f"search seed {s}: {fields[s]['status']}")
    return [row(s, fields[s]) for s in cfg.search_seeds]


def _final_eval(pcfg: Any, methods: list[Method], setting: str, outdir: Path,
                log: Callable[[str], None]) -> pd.DataFrame:
    """The protocol call (a seam for tests)."""
    return run_protocol(pcfg, methods, [setting], outdir, log=log)


def method_key(method: str, seed: int) -> str:
    """Protocol key of search seed ``seed``'s winner."""
    return f"rep_{method}_s{int(seed)}"


def run(params: dict[str, Any], outdir: str | os.PathLike, method: str | None = None
        ) -> dict[str, Any]:
    """Replicate ``method``'s search (None = the first of ``replication.methods``)."""
    method = method or list((params.get("replication") or {}).get("methods") or METHOD_STAGES)[0]
    cfg = config_from_params(params, method)  # typed config, built once here
    outdir = Path(outdir)
    sp = with_setting(params, cfg.setting)
    base = protocol_config(sp)
    policy = methods_from_params(params, [method])[0].policy
    # the final training seed must be fresh for every replicated search: refused before any work
    pcfg = _protocol_for(base, cfg, {t for s in cfg.search_seeds
                                     for t in search_seeds(search_params(params, cfg, s, Path(".")))})
    with start_run(outdir, stage="replication", params=params) as r:
        r.seeds.update({"search": list(cfg.search_seeds), "train": [cfg.train_seed],
                        "manifest": {"purpose": "test", "n": base.episodes}})
        r.extra["concurrent_searches"] = cfg.concurrent
        rows = _run_searches(params, cfg, outdir, r.log)
        ok = [row for row in rows if row["status"] == "ok"]
        if ok:
            ms = [Method(key=method_key(method, row["search_seed"]),
                         label=f"{method} (search seed {row['search_seed']})",
                         reward=f"file:{row['winner']}", policy=policy) for row in ok]
            tidy = _final_eval(pcfg, ms, cfg.setting, outdir / "final", r.log)
            _fill(rows, tidy, cfg)
        table = pd.DataFrame(rows)
        table.to_csv(outdir / "replication.csv", index=False)
        metrics = _metrics(table, cfg)
        write_json(outdir / "metrics.json", metrics)
        r.extra["metrics"] = metrics
        bad = [row for row in rows if row["status"] == NO_VALID]
        if bad:
            raise NoValidRewardError(
                f"replication ({method}): {len(bad)} of {len(rows)} search seed(s) found no "
                f"valid reward: {', '.join(str(b['search_seed']) for b in bad)} (reasons in "
                f"{outdir / 'replication.csv'}); the other rows are written.")
    return {"table": str(outdir / "replication.csv"), "metrics": metrics}


def _protocol_for(base: Any, cfg: ReplicationConfig, search_train: set[int]) -> Any:
    """The final protocol with the one training seed; the protocol config refuses it when it is
    also a training seed of a replicated search (``search_train``)."""
    import dataclasses

    return dataclasses.replace(base, train_seeds=(cfg.train_seed,),
                               search_seeds=tuple(sorted(set(base.search_seeds) | search_train)))


def _fill(rows: list[dict[str, Any]], tidy: pd.DataFrame, cfg: ReplicationConfig) -> None:
    """Copy each winner's final metrics at ``cfg.human_num`` into its row."""
    at = tidy[tidy["H"] == cfg.human_num]
    for row in rows:
        if row["status"] != "ok":
            continue
        g = at[at["method"] == method_key(cfg.method, row["search_seed"])]
        if not len(g):
            continue
        t = g.iloc[0]
        row.update({"train_seed": int(t["train_seed"]), "H": cfg.human_num,
                    "trained_ok": bool(t["ok"]), "episodes": t.get("episodes"),
                    **{m: float(t[m]) for m in ROW_METRICS}, "run_key": t["run_key"],
                    "run_folder": t["run_folder"]})


def _metrics(table: pd.DataFrame, cfg: ReplicationConfig) -> dict[str, Any]:
    """SR / CR mean and sample std over the search seeds that trained (NaN std below 2)."""
    ok = table[table["status"] == "ok"] if len(table) else table
    out: dict[str, Any] = {"method": cfg.method, "setting": cfg.setting, "H": cfg.human_num,
                           "search_seeds": len(table), "ok": int(len(ok))}
    for m in ("SR", "CR"):
        v = ok[m].dropna().to_numpy(dtype=float) if m in ok else []
        out[m] = float(v.mean()) if len(v) else None
        out[f"{m}_std"] = float(v.std(ddof=1)) if len(v) > 1 else None
    return out
