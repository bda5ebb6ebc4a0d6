"""What a finished run recorded, stage by stage, in the plan's terms (``evonav plan --check``):
trainings, env-steps, evaluation episodes and proposer calls read from the accounting the stages
write (``costs.csv``, the final protocol's ``tidy.csv``, the LLM ledgers ``llm/usage.jsonl`` /
``llm_calls.csv``), beside :func:`evonav.report.plan.build_plan`'s numbers.

A final-evaluation run is counted once, in the first stage (in :data:`~evonav.report.plan.STAGES`
order) whose ``tidy.csv`` holds its ``run_key``; later stages that list it found it in the cache.
A quantity a stage does not record is ``None`` (not compared). The plan's numbers are upper
bounds, so a recorded count may be lower where code was shared (a Stage II / III version measured
before, ablation rows with the same reward, a CARD iteration that failed TPE): :func:`compare`
says ``=`` (equal), ``<`` (fewer recorded) or ``>`` (more recorded than planned: a plan bug).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping, Sequence

import pandas as pd

from evonav.report.plan import PER_METHOD, PER_SETTING, STAGES, StagePlan
from evonav.search.budget import METHOD_STAGES

#: Search stages with a ``costs.csv`` (one row per training) and a ledger.
SEARCH = ("stage2", "stage3", "eureka", "card", "card_trainall", "proxy_consistency")
#: Quantities compared.
COMPARED = ("trainings", "env_steps", "eval_episodes", "llm_calls")


def _ledger_calls(folder: Path) -> int | None:
    """Proposer calls of one stage folder: rows of ``llm_calls.csv`` (Eureka / CARD) or lines
    of ``llm/usage.jsonl`` (EvoNav's stages)."""
    calls = folder / "llm_calls.csv"
    if calls.is_file():
        try:
            return int(len(pd.read_csv(calls)))
        except pd.errors.EmptyDataError:
            return 0
    usage = folder / "llm" / "usage.jsonl"
    if usage.is_file():
        return sum(1 for line in usage.read_text().splitlines() if line.strip())
    return None


def _costs(folder: Path) -> tuple[int, int] | None:
    f = folder / "costs.csv"
    if not f.is_file():
        return None
    try:
        c = pd.read_csv(f)
    except pd.errors.EmptyDataError:
        return 0, 0
    return int(len(c)), int(c["env_steps"].sum()) if len(c) else 0


def _add(acc: dict[str, Any], key: str, v: int | None) -> None:
    if v is None:
        return
    acc[key] = (acc.get(key) or 0) + int(v)


def _tidy(folder: Path, seen: set[str], acc: dict[str, Any]) -> None:
    """New final-protocol runs of one ``tidy.csv`` (run keys not seen before) and their
    evaluation episodes."""
    f = folder / "tidy.csv"
    if not f.is_file():
        return
    t = pd.read_csv(f)
    new = t[~t["run_key"].astype(str).isin(seen)]
    runs = new.drop_duplicates("run_key")
    _add(acc, "trainings", len(runs))
    _add(acc, "env_steps", int(runs["env_steps"].sum()) if len(runs) else 0)
    _add(acc, "eval_episodes", int(new.drop_duplicates(["run_key", "H"])["episodes"].sum())
         if len(new) else 0)
    seen.update(t["run_key"].astype(str))


def _folders(root: Path, stage: str, settings: Sequence[str],
             methods: Sequence[str] = ()) -> list[Path]:
    base = root / "out" / stage
    if stage in PER_METHOD:
        return [base / m for m in methods]
    return [base / s for s in settings] if stage in PER_SETTING else [base]


def _search_stage(d: Path, acc: dict[str, Any]) -> None:
    """One search stage run inside another stage's folder (the LLM comparison's, a replicated
    search's): its trainings (``costs.csv``; Stage I has none) and proposer calls."""
    if not (d / "run.json").is_file():
        return
    c = _costs(d)
    if c:
        _add(acc, "trainings", c[0])
        _add(acc, "env_steps", c[1])
    _add(acc, "llm_calls", _ledger_calls(d))


def _replicated(f: Path, acc: dict[str, Any], seen: set[str]) -> None:
    """A replication entry: every search seed's stage folders, then its final runs."""
    for run in sorted((f / "runs").glob("seed*")):
        for st in sorted({s for stages in METHOD_STAGES.values() for s in stages}):
            _search_stage(run / st, acc)
    _tidy(f / "final", seen, acc)


def recorded(root: str | Path, params: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """``{stage: {trainings, env_steps, eval_episodes, llm_calls}}`` of the run under ``root``
    (the repository folder holding ``out/``); a stage whose files are absent is left out."""
    root = Path(root)
    settings = list(params.get("settings") or ["random"])
    methods = list((params.get("replication") or {}).get("methods") or ())
    seen: set[str] = set()
    out: dict[str, dict[str, Any]] = {}
    for stage in STAGES:
        acc: dict[str, Any] = {}
        for f in _folders(root, stage, settings, methods):
            if not (f / "run.json").is_file():
                continue
            acc.setdefault("runs", 0)
            acc["runs"] += 1
            if stage in SEARCH:
                c = _costs(f)
                if c:
                    _add(acc, "trainings", c[0])
                    _add(acc, "env_steps", c[1])
            if stage == "stage1" or stage in SEARCH[:-1]:
                _add(acc, "llm_calls", _ledger_calls(f))
            if stage in ("baselines_learned", "ablation") or stage.startswith("final_"):
                _tidy(f, seen, acc)
            if stage == "llm_comparison":
                for run in sorted((f / "runs").glob("*")):
                    for k in (1, 2, 3):
                        _search_stage(run / f"stage{k}", acc)
                    _tidy(run / "final", seen, acc)
            if stage in PER_METHOD:
                _replicated(f, acc, seen)
        if acc:
            out[stage] = acc
    return out


def compare(plans: Sequence[StagePlan], rec: Mapping[str, Mapping[str, Any]]
            ) -> list[dict[str, Any]]:
    """One row per stage the run recorded: planned and recorded value of every quantity of
    :data:`COMPARED` it records, with ``=``, ``<`` or ``>``."""
    rows = []
    by = {p.stage: p for p in plans}
    for stage, r in rec.items():
        p = by[stage]
        for q in COMPARED:
            if q not in r:
                continue
            planned, got = int(getattr(p, q)), int(r[q])
            rows.append({"stage": stage, "quantity": q, "planned": planned, "recorded": got,
                         "check": "=" if got == planned else ("<" if got < planned else ">")})
    return rows


def load_run_params(root: str | Path) -> dict[str, Any]:
    """The params of a finished run: ``out/system/run.json``'s, else ``params.yaml`` under
    ``root``."""
    root = Path(root)
    rj = root / "out" / "system" / "run.json"
    if rj.is_file():
        return dict(json.loads(rj.read_text())["params"])
    from evonav.params import load_params

    return load_params(root / "params.yaml")


__all__ = ["recorded", "compare", "load_run_params", "COMPARED", "SEARCH"]
