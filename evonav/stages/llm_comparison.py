"""Stage ``llm_comparison``: the paper's LLM comparison (appendix, ``tab:llm_comparison``).

For every proposer configuration of ``llm_comparison.runs`` the EvoNav search runs again with
that proposer (the stage modules :mod:`evonav.stages.stage1` / ``stage2`` / ``stage3``, as far as
``llm_comparison.stages`` says), in ``out/llm_comparison/runs/<label>/stage<k>/`` (each with its
own recorded transcript ``llm/``). Its winner (R1[0], R2[0] or Stage III's best) is retrained
with fresh seeds and evaluated on the held-out ``test`` manifest by the final-evaluation protocol
(:mod:`evonav.rl.protocol`, shared cache ``final_eval.cache_dir``), like every learned row; the
CrowdNav++ row is the same protocol run ``baselines_learned`` makes (a cache hit once it ran).

A configuration whose server does not answer a short ``GET /models`` (``reach_timeout_s``) is
reported ``not run`` with the reason and never blocks the other rows; one with a ``transcript``
folder replays it (``llm.mode: replay``) and needs no server. A search that fails is reported
``failed`` with its message. A search that refuses because the model never wrote enough valid
reward code (Stage I's ``stage1.on_few_valid: fail``) is the row ``no valid reward`` (its
message in ``runs/<label>/refusal.txt``); the other rows are still made and written, then the
stage stops with a :class:`~evonav.stages._errors.NoValidRewardError` naming each such run. With
``stage1.on_few_valid: continue`` Stage I hands on what is valid (the seed at worst) and the row
says so in its ``reason``.

Outputs: ``llm_comparison.csv`` (one row per configuration + CrowdNav++: model, size, SR ± std
in percent at ``table_main.human_num``, tokens, cost, status, reason, and the files / run keys
behind each number), ``.md``, ``.tex``, ``llm_comparison.png``/``.pdf``, ``metrics.json``.
Code of the tables: :mod:`evonav.report.llm_comparison`.
"""

from __future__ import annotations

import copy
import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

from evonav.llm.factory import PROPOSERS
from evonav.report import llm_comparison as rl
from evonav.rl.protocol import Method, methods_from_params, run_protocol
from evonav.rl.protocol import config_from_params as protocol_config
from evonav.runrecord import start_run, write_json
from evonav.stages._common import with_setting
from evonav.stages._errors import NoValidRewardError
from evonav.stages._reach import server_reachable
from evonav.stages.stage1 import Stage1HandoffError

#: Status of a row whose search refused for want of valid reward code.
NO_VALID = "no valid reward"

#: Keys of a run entry that are not ``llm`` keys.
OWN_KEYS = ("label", "size", "transcript")


@dataclass(frozen=True)
class LLMRun:
    """One proposer configuration: ``label`` (row name, file-safe), ``size`` (as known, e.g.
    "70B", "Closed"), ``transcript`` (a recorded folder to replay, laid out like
    ``runs/<label>``: ``stage<k>/llm``; for a Stage I-only comparison also a single ``llm``
    store), ``llm``: the keys it sets on top of the ``llm`` group (proposer, base_url, model,
    offline_library, temperature, prices, ...)."""

    label: str
    llm: Mapping[str, Any]
    size: str | None = None
    transcript: str | None = None

    def __post_init__(self) -> None:
        if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._-]*", self.label):
            raise ValueError(f"llm_comparison.runs: label {self.label!r} must be letters, digits, "
                             ". _ - (it names the run's folder)")
        kind = self.llm.get("proposer", "offline")
        if kind not in PROPOSERS:
            raise ValueError(f"llm_comparison.runs[{self.label}]: proposer must be one of "
                             f"{PROPOSERS}, got {kind!r}")

    @property
    def key(self) -> str:
        """Method key in the protocol (letters, digits, _)."""
        return "lc_" + re.sub(r"[^A-Za-z0-9]", "_", self.label)

    @property
    def proposer(self) -> str:
        return str(self.llm.get("proposer", "offline"))

    def model_name(self) -> str:
        if self.proposer == "offline":
            return f"offline GP ({self.llm.get('offline_library') or 'expert'} library)"
        return str(self.llm.get("model") or "?")


@dataclass(frozen=True)
class ComparisonConfig:
    runs: tuple[LLMRun, ...]
    stages: int = 1
    setting: str = "random"
    human_num: int = 20
    reach_timeout_s: float = 3.0
    baseline: str = "crowdnav"
    paper_values: str = str(rl.PAPER_VALUES)
    extra: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.stages not in (1, 2, 3):
            raise ValueError(f"llm_comparison.stages must be 1, 2 or 3, got {self.stages!r}")
        labels = [r.label for r in self.runs]
        if len(set(labels)) != len(labels):
            raise ValueError(f"llm_comparison.runs: labels must be unique, got {labels}")


def config_from_params(params: Mapping[str, Any]) -> ComparisonConfig:
    g = dict(params.get("llm_comparison") or {})
    runs = []
    for d in g.get("runs") or []:
        d = dict(d)
        runs.append(LLMRun(label=str(d.get("label")), size=d.get("size"),
                           transcript=d.get("transcript"),
                           llm={k: v for k, v in d.items() if k not in OWN_KEYS and v is not None}))
    setting = g.get("setting") or (params.get("settings") or ["random"])[0]
    return ComparisonConfig(runs=tuple(runs), stages=int(g.get("stages", 1)), setting=str(setting),
                            human_num=int((params.get("table_main") or {}).get("human_num", 20)),
                            reach_timeout_s=float(g.get("reach_timeout_s", 3.0)),
                            baseline=str(g.get("baseline", "crowdnav")),
                            paper_values=str(g.get("paper_values") or rl.PAPER_VALUES))


def _stage_module(k: int) -> Any:
    from evonav.stages import stage1, stage2, stage3

    return {1: stage1, 2: stage2, 3: stage3}[k]


def replay_dir(transcript: str | Path, k: int) -> Path:
    """The recorded store of stage ``k`` in a transcript folder (see :class:`LLMRun`)."""
    t = Path(transcript)
    for cand in (t / f"stage{k}" / "llm", t / f"stage{k}"):
        if (cand / "exchanges").is_dir():
            return cand
    if k == 1 and (t / "exchanges").is_dir():
        return t
    raise FileNotFoundError(f"no recorded transcript for stage {k} in {t} (expected "
                            f"{t}/stage{k}/llm/exchanges)")


def search_params(params: Mapping[str, Any], run: LLMRun, rundir: Path, k: int) -> dict[str, Any]:
    """``params`` for stage ``k`` of ``run``'s search: its ``llm`` keys over the ``llm`` group,
    the stages' inputs in ``rundir``, replay from the transcript when it has one."""
    p = copy.deepcopy(dict(params))
    llm = {**dict(p.get("llm") or {}), **dict(run.llm)}
    llm.pop("replay_dir", None)
    if run.transcript:
        llm.update(mode="replay", replay_dir=str(replay_dir(run.transcript, k)))
    p["llm"] = llm
    p["stage2"] = {**p["stage2"], "input": str(rundir / "stage1" / "population.json")}
    p["stage3"] = {**p["stage3"], "input": str(rundir / "stage2" / "population.json")}
    return p


def winner(rundir: Path, stages: int) -> Path:
    """The reward file of the search's winner after ``stages`` stages (written for R1/R2)."""
    if stages == 3:
        return rundir / "stage3" / "best" / "reward.py"
    pop = json.loads((rundir / f"stage{stages}" / "population.json").read_text())
    best = pop["candidates"][0]
    out = rundir / "winner"
    out.mkdir(parents=True, exist_ok=True)
    (out / "reward.py").write_text(best["source"])
    write_json(out / "meta.json", {"id": best["id"], "from": f"stage{stages}/population.json",
                                   "rank": 1})
    return out / "reward.py"


def _final_eval(cfg: Any, methods: list[Method], settings: list[str], outdir: Path,
                log: Callable[[str], None]) -> Any:
    """The protocol call (a seam for tests)."""
    return run_protocol(cfg, methods, settings, outdir, log=log)


def _one(params: Mapping[str, Any], cc: ComparisonConfig, run: LLMRun, rundir: Path, pcfg: Any,
         policy: str, log: Callable[[str], None]) -> dict[str, Any]:
    """Search, retrain and evaluate one configuration; a row of :func:`rl.row`."""
    replayed = bool(run.transcript)
    if run.proposer == "openai" and not replayed:
        ok, why = server_reachable(run.llm.get("base_url"), cc.reach_timeout_s)
        if not ok:
            log(f"{run.label}: not run: {why}")
            return rl.not_run(run, "not run", why)
    try:
        for k in range(1, cc.stages + 1):
            log(f"{run.label}: stage {k}")
            _stage_module(k).run(search_params(params, run, rundir, k), rundir / f"stage{k}",
                                 setting=cc.setting)
        reward = winner(rundir, cc.stages)
    except (Stage1HandoffError, NoValidRewardError) as e:  # a row now, a refusal at the end
        rundir.mkdir(parents=True, exist_ok=True)
        (rundir / "refusal.txt").write_text(str(e) + "\n")
        log(f"{run.label}: the search found no valid reward: {e}")
        return rl.not_run(run, NO_VALID, f"the {run.label} search found no valid reward "
                          f"(see {rundir / 'refusal.txt'})",
                          ledgers=rl.ledger_files(rundir, cc.stages))
    except Exception as e:  # a failed search is a row, not the end of the stage
        log(f"{run.label}: search failed: {type(e).__name__}: {e}")
        first = str(e).splitlines()[0][:300] if str(e) else ""
        return rl.not_run(run, "failed", f"search failed: {type(e).__name__}: {first}",
                          ledgers=rl.ledger_files(rundir, cc.stages))
    method = Method(key=run.key, label=run.label, reward=f"file:{reward}", policy=policy)
    try:
        tidy = _final_eval(pcfg, [method], [cc.setting], rundir / "final", log)
    except Exception as e:  # e.g. the training workers died: this row fails, the others go on
        log(f"{run.label}: final evaluation failed: {type(e).__name__}: {e}")
        return rl.not_run(run, "failed", f"final evaluation failed: {type(e).__name__}: "
                          f"{str(e).splitlines()[0][:300] if str(e) else ''}",
                          ledgers=rl.ledger_files(rundir, cc.stages))
    out = rl.row(run, tidy, rundir / "final" / "tidy.csv", cc.human_num,
                 rl.ledger_files(rundir, cc.stages), replayed=replayed,
                 prices=run.llm.get("prices") or (params.get("llm") or {}).get("prices") or {},
                 winner=str(reward))
    short = shortfall_note(rundir)
    if short:
        out["reason"] = "; ".join(x for x in (out.get("reason"), short) if x)
    return out


def shortfall_note(rundir: Path) -> str:
    """What a run's row must say when Stage I handed on fewer valid candidates than Stage II
    takes (``stage1.on_few_valid: continue``); '' when it did not."""
    p = rundir / "stage1" / "metrics.json"
    m = json.loads(p.read_text()) if p.is_file() else {}
    if not m.get("handoff_short"):
        return ""
    pop_path = rundir / "stage1" / "population.json"
    ids = ([c["id"] for c in json.loads(pop_path.read_text())["candidates"]]
           if pop_path.is_file() else [])
    seed_only = bool(ids) and all(i.endswith("-seed") for i in ids)
    return (f"Stage I found only {len(ids)} valid candidate(s) (stage1.on_few_valid: continue)"
            + ("; the winner is the seed reward, not one the model wrote" if seed_only else ""))


def refusal_message(rows: list[dict[str, Any]], outdir: Path) -> str | None:
    """The stage's refusal when some run's search found no valid reward (None if none did)."""
    bad = [r for r in rows if r.get("status") == NO_VALID]
    if not bad:
        return None
    lines = [f"llm_comparison: {len(bad)} of {len(rows) - 1} proposer configuration(s) found no "
             f"valid reward: {', '.join(r['label'] for r in bad)}."]
    for r in bad:
        p = outdir / "runs" / r["label"] / "refusal.txt"
        text = p.read_text().strip() if p.is_file() else r["reason"]
        lines += [f"[{r['label']}]", *("  " + ln for ln in text.splitlines())]
    lines.append(f"The table with every row is written ({outdir / 'llm_comparison.csv'}). To "
                 f"finish without this refusal, switch those runs' proposer or model in "
                 f"llm_comparison.runs, or set stage1.on_few_valid: continue (their rows are "
                 f"then their valid candidates, the seed at worst, and say so).")
    return "\n".join(lines)


def run(params: dict[str, Any], outdir: str | os.PathLike) -> dict[str, Any]:
    cc = config_from_params(params)  # typed config, built once here
    outdir = Path(outdir)
    sp = with_setting(params, cc.setting)
    pcfg = protocol_config(sp)  # winners: as final_evonav / ablation (one setting)
    base_cfg = protocol_config(params)  # CrowdNav++: as baselines_learned (cache hit)
    policy = methods_from_params(params, [cc.baseline])[0].policy
    with start_run(outdir, stage="llm_comparison", params=params) as r:
        r.seeds.update({"train": list(pcfg.train_seeds), "search": params.get("seed", 0),
                        "manifest": {"purpose": "test", "n": pcfg.episodes}})
        rows = []
        for run_ in cc.runs:
            rows.append(_one(sp, cc, run_, outdir / "runs" / run_.label, pcfg, policy, r.log))
        base = methods_from_params(params, [cc.baseline])
        tidy = _final_eval(base_cfg, base, [cc.setting], outdir / "baseline", r.log)
        rows.append(rl.baseline_row(base[0], tidy, outdir / "baseline" / "tidy.csv", cc.human_num))
        table = rl.build_table(rows, rl.load_paper_values(cc.paper_values), stages=cc.stages,
                               setting=cc.setting, preset=str(params.get("preset", "?")))
        files = {"csv": outdir / "llm_comparison.csv", "md": outdir / "llm_comparison.md",
                 "tex": outdir / "llm_comparison.tex", "figure": outdir / "llm_comparison.png",
                 "metrics": outdir / "metrics.json"}
        table.to_csv(files["csv"], index=False)
        files["md"].write_text(rl.to_markdown(table, rl.load_paper_values(cc.paper_values)))
        files["tex"].write_text(rl.to_latex(table))
        rl.plot(table, files["figure"])
        metrics = rl.headline(table)
        write_json(files["metrics"], metrics)
        r.extra["rows"] = {row["label"]: row["status"] for row in rows}
        refusal = refusal_message(rows, outdir)
        if refusal is not None:
            raise NoValidRewardError(refusal)
    return {"files": {k: str(v) for k, v in files.items()}, "metrics": metrics,
            "table": rl.display(table)}
