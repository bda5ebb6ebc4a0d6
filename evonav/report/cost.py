"""The paper's cost table (appendix, ``tab:cost_simple``): what each method's search cost, read
only from the accounting the stages recorded while they ran (never estimated afterwards).

Per method x part x setting (:data:`SOURCES`):

* trainings, failed trainings, env-steps, training CPU-hours, GPU-hours: ``costs.csv`` of a search
  stage (one row per training: ``env_steps``, ``cpu_s``, ``gpu_s`` = wall time on a CUDA device);
  for a final evaluation, ``tidy.csv`` (one run per ``run_key``: ``env_steps``, ``train_cpu_s``,
  ``train_gpu_s``, recorded when the run was trained, also when the stage found it cached);
  Stage I trains nothing: its CPU is the stage's own (``run.json`` ``cpu_s + cpu_children_s``:
  the stage process and its sandboxed scoring workers);
* ``stage_cpu_h`` (search stages, for reference, not priced): ``run.json`` of the stage's last
  invocation, the process and its reaped children; training workers started by the forkserver are
  not its children, so this is a lower bound;
* LLM calls and tokens: the usage ledger (``llm/usage.jsonl`` of EvoNav's stages, ``llm_calls.csv``
  of Eureka / CARD), prompt + completion tokens as the server reported them;
* money at :class:`Prices` (params ``cost.prices``; defaults derived from the paper's table,
  :data:`PAPER_PRICES`): ``gpu_usd``, ``llm_usd``, ``total_usd`` = GPU + LLM (the paper's total),
  and ``cpu_usd`` / ``total_cpu_priced_usd`` = CPU + LLM, so a CPU-only run (GPU-hours 0) still
  compares the methods' compute.

Savings (the paper's "Savings" row): ``100 * (1 - EvoNav / CARD)`` of the searches' GPU-hours and
totals, for CARD in both skip settings, plus the same of CPU-hours and CPU-priced totals, measured,
labelled (column ``budget``) with the search budget the runs were made under. The search budget
itself (what each method may train and spent) and the savings by schedule under both budget
readings (equal, published) are :mod:`evonav.report.cost_budget`'s rows.
A missing input shows as ``status = missing`` with the reason, never as zero.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping

import pandas as pd

from evonav.report import cost_budget as cb

PAPER_VALUES = Path(__file__).with_name("paper_cost.csv")
#: Prices derived from tab:cost_simple: $18.00 / 36 GPU-h = $4.60 / 9.2 GPU-h = $0.50 per GPU-hour;
#: $0.21 / 720K tokens = $0.2917 per 1M tokens (72K -> $0.021, printed $0.02), one blended rate
#: (the paper does not split prompt from completion). cpu_per_hour is ours (see docs/fidelity.md).
PAPER_PRICES = {"gpu_per_hour": 0.50, "cpu_per_hour": 0.04, "prompt_per_1m": 0.2917,
                "completion_per_1m": 0.2917}
#: (method, part, kind, folder relative to the repo root; {setting} filled in).
SOURCES: tuple[tuple[str, str, str, str], ...] = (
    ("EvoNav", "Stage I", "stage1", "out/stage1/{setting}"),
    ("EvoNav", "Stage II", "search", "out/stage2/{setting}"),
    ("EvoNav", "Stage III", "search", "out/stage3/{setting}"),
    ("EvoNav", "final evaluation", "final:evonav", "out/final_evonav/{setting}"),
    ("Eureka", "search", "search", "out/eureka/{setting}"),
    ("Eureka", "final evaluation", "final:eureka", "out/final_eureka/{setting}"),
    ("CARD", "search", "search", "out/card/{setting}"),
    ("CARD", "final evaluation", "final:card", "out/final_card/{setting}"),
    ("CARD (train anyway)", "search", "search", "out/card_trainall/{setting}"),
    ("CrowdNav++", "final evaluation", "final:crowdnav", "out/baselines_learned"),
)
#: Parts summed into EvoNav's "search" row.
EVONAV_SEARCH = ("Stage I", "Stage II", "Stage III")
COUNTED = ("trainings", "failed_trainings", "env_steps", "cpu_h", "gpu_h", "stage_cpu_h",
           "llm_calls", "prompt_tokens", "completion_tokens", "tokens")
MONEY = ("gpu_usd", "cpu_usd", "llm_usd", "total_usd", "total_cpu_priced_usd")
UNITS = {"trainings": "count", "failed_trainings": "count", "env_steps": "steps", "cpu_h": "h",
         "gpu_h": "h", "stage_cpu_h": "h", "llm_calls": "count", "prompt_tokens": "tokens",
         "completion_tokens": "tokens", "tokens": "tokens", **{m: "USD" for m in MONEY},
         "gpu_savings": "percent", "total_savings": "percent", "cpu_savings": "percent",
         "total_cpu_priced_savings": "percent", **cb.UNITS}
LONG_COLUMNS = ("setting", "method", "part", "quantity", "value", "unit", "status", "source",
                "budget", "paper", "paper_unit")
#: (savings row name, CARD method it compares EvoNav's search with).
SAVINGS = (("EvoNav vs CARD", "CARD"), ("EvoNav vs CARD (train anyway)", "CARD (train anyway)"))
SAVED = (("gpu_savings", "gpu_h"), ("total_savings", "total_usd"), ("cpu_savings", "cpu_h"),
         ("total_cpu_priced_savings", "total_cpu_priced_usd"))


@dataclass(frozen=True)
class Prices:
    """GPU and CPU $ per hour, token $ per 1M (prompt, completion)."""

    gpu_per_hour: float = PAPER_PRICES["gpu_per_hour"]
    cpu_per_hour: float = PAPER_PRICES["cpu_per_hour"]
    prompt_per_1m: float = PAPER_PRICES["prompt_per_1m"]
    completion_per_1m: float = PAPER_PRICES["completion_per_1m"]

    @classmethod
    def from_params(cls, d: Mapping[str, Any] | None) -> "Prices":
        d = dict(d or {})
        unknown = set(d) - set(PAPER_PRICES)
        if unknown:
            raise ValueError(f"cost.prices: unknown keys {sorted(unknown)}; known: {sorted(PAPER_PRICES)}")
        return cls(**{k: float(v) for k, v in d.items()})


def _row(setting: str, method: str, part: str, q: str, value: Any, source: str,
         status: str = "ok") -> dict[str, Any]:
    v = float(value) if value is not None and status == "ok" else math.nan
    return {"setting": setting, "method": method, "part": part, "quantity": q, "value": v,
            "unit": UNITS[q], "status": status, "source": source, "budget": ""}


def _missing(setting: str, method: str, part: str, reason: str) -> list[dict[str, Any]]:
    return [_row(setting, method, part, q, None, reason, "missing") for q in COUNTED]


def _ledger(folder: Path) -> tuple[dict[str, float], str] | None:
    """(calls, prompt, completion) from ``llm_calls.csv`` or ``llm/usage.jsonl``."""
    calls = folder / "llm_calls.csv"
    if calls.is_file():
        try:
            df = pd.read_csv(calls)
        except pd.errors.EmptyDataError:
            df = pd.DataFrame(columns=["prompt_tokens", "completion_tokens"])
        return ({"llm_calls": len(df), "prompt_tokens": float(df["prompt_tokens"].sum()),
                 "completion_tokens": float(df["completion_tokens"].sum())}, str(calls))
    usage = folder / "llm" / "usage.jsonl"
    if usage.is_file():
        from evonav.llm.usage import UsageLedger

        t = UsageLedger.load(usage).totals()
        return ({"llm_calls": t["calls"], "prompt_tokens": t["prompt_tokens"],
                 "completion_tokens": t["completion_tokens"]}, str(usage))
    return None


def _run_json_cpu(folder: Path) -> tuple[float, str] | None:
    p = folder / "run.json"
    if not p.is_file():
        return None
    d = json.loads(p.read_text())
    return (float(d.get("cpu_s") or 0.0) + float(d.get("cpu_children_s") or 0.0)) / 3600.0, \
        f"{p} (cpu_s + cpu_children_s)"


def measure_part(root: Path, method: str, part: str, kind: str, folder: str,
                 setting: str) -> list[dict[str, Any]]:
    """The counted quantities (:data:`COUNTED`) of one method part from its recorded files."""
    f = root / folder.format(setting=setting)
    rows: list[dict[str, Any]] = []
    add = lambda q, v, src: rows.append(_row(setting, method, part, q, v, src))  # noqa: E731
    if kind.startswith("final:"):
        tidy = f / "tidy.csv"
        if not tidy.is_file():
            return _missing(setting, method, part, f"{tidy} not found (stage not run)")
        t = pd.read_csv(tidy)
        t = t[(t["method"] == kind[6:]) & (t["setting"] == setting)].drop_duplicates("run_key")
        if not len(t):
            return _missing(setting, method, part, f"{tidy} has no {kind[6:]} rows in {setting}")
        src = f"{tidy} runs {','.join(sorted(t['run_key'].astype(str)))}"
        add("trainings", len(t), src)
        add("failed_trainings", int((~t["ok"].astype(bool)).sum()), src)
        add("env_steps", t["env_steps"].sum(), src)
        add("cpu_h", t["train_cpu_s"].sum() / 3600.0, src + " (train_cpu_s)")
        add("gpu_h", t["train_gpu_s"].fillna(0).sum() / 3600.0 if "train_gpu_s" in t else 0.0,
            src + " (train_gpu_s)")
        for q in ("llm_calls", "prompt_tokens", "completion_tokens", "tokens"):
            add(q, 0, f"{tidy} (the protocol makes no LLM calls)")
        rows.append(_row(setting, method, part, "stage_cpu_h", None,
                         "not counted for final evaluations (cached runs)", "missing"))
        return rows
    led = _ledger(f)
    if kind == "stage1":
        cpu = _run_json_cpu(f)
        if cpu is None or led is None:
            return _missing(setting, method, part, f"{f}/run.json or its llm ledger not found (stage not run)")
        for q in ("trainings", "failed_trainings", "env_steps", "gpu_h"):
            add(q, 0, f"{f} (Stage I trains no policy)")
        add("cpu_h", cpu[0], cpu[1])
        add("stage_cpu_h", cpu[0], cpu[1])
    else:
        costs = f / "costs.csv"
        if not costs.is_file() or led is None:
            return _missing(setting, method, part, f"{costs} or its llm ledger not found (stage not run)")
        try:
            c = pd.read_csv(costs)
        except pd.errors.EmptyDataError:
            c = pd.DataFrame(columns=["env_steps", "cpu_s", "wall_s", "ok"])
        src = str(costs)
        add("trainings", len(c), src)
        add("failed_trainings", int((~c["ok"].astype(bool)).sum()) if len(c) else 0, src)
        add("env_steps", c["env_steps"].sum(), src + " (env_steps)")
        add("cpu_h", c["cpu_s"].sum() / 3600.0, src + " (cpu_s)")
        if "gpu_s" in c:
            add("gpu_h", c["gpu_s"].fillna(0).sum() / 3600.0, src + " (gpu_s)")
        else:  # files written before gpu_s existed: wall time of trainings on a CUDA device
            gpu = c[c["device"].astype(str).str.startswith("cuda")] if "device" in c else c.iloc[:0]
            add("gpu_h", gpu["wall_s"].sum() / 3600.0, src + " (wall_s of cuda rows)")
        cpu = _run_json_cpu(f)
        rows.append(_row(setting, method, part, "stage_cpu_h", cpu[0] if cpu else None,
                         cpu[1] if cpu else f"{f}/run.json not found",
                         "ok" if cpu else "missing"))
    calls, lsrc = led
    add("llm_calls", calls["llm_calls"], lsrc)
    add("prompt_tokens", calls["prompt_tokens"], lsrc)
    add("completion_tokens", calls["completion_tokens"], lsrc)
    add("tokens", calls["prompt_tokens"] + calls["completion_tokens"], lsrc + " (prompt + completion)")
    return rows


def _sum_parts(rows: list[dict[str, Any]], setting: str, method: str, parts: Iterable[str],
               part: str) -> list[dict[str, Any]]:
    """One part summing ``parts`` of ``method`` (missing when any of them is)."""
    parts = tuple(parts)
    out = []
    for q in COUNTED:
        got = [r for r in rows if r["setting"] == setting and r["method"] == method
               and r["part"] in parts and r["quantity"] == q]
        bad = [r for r in got if r["status"] != "ok"]
        if bad or len(got) != len(parts):
            out.append(_row(setting, method, part, q, None, "missing: " + "; ".join(
                f"{r['part']}: {r['source']}" for r in bad), "missing"))
        else:
            out.append(_row(setting, method, part, q, sum(r["value"] for r in got),
                            " + ".join(f"[{r['part']}] {r['source']}" for r in got)))
    return out


def add_money(rows: list[dict[str, Any]], prices: Prices) -> list[dict[str, Any]]:
    """The :data:`MONEY` quantities of every (setting, method, part) from its counted ones."""
    out = list(rows)
    keys = list(dict.fromkeys((r["setting"], r["method"], r["part"]) for r in rows))
    for s, m, p in keys:
        v = {r["quantity"]: r for r in rows if (r["setting"], r["method"], r["part"]) == (s, m, p)}

        def money(q: str, parts: dict[str, float], how: str) -> dict[str, Any]:
            bad = [k for k in parts if v[k]["status"] != "ok"]
            if bad:
                return _row(s, m, p, q, None, f"missing: {', '.join(bad)}", "missing")
            return _row(s, m, p, q, sum(v[k]["value"] * f for k, f in parts.items()), how)

        g, c = prices.gpu_per_hour, prices.cpu_per_hour
        tp, tc = prices.prompt_per_1m / 1e6, prices.completion_per_1m / 1e6
        out.append(money("gpu_usd", {"gpu_h": g}, f"gpu_h x {g} $/GPU-h (cost.prices)"))
        out.append(money("cpu_usd", {"cpu_h": c}, f"cpu_h x {c} $/CPU-h (cost.prices)"))
        llm = f"prompt x {prices.prompt_per_1m} + completion x {prices.completion_per_1m} $/1M tokens (cost.prices)"
        out.append(money("llm_usd", {"prompt_tokens": tp, "completion_tokens": tc}, llm))
        out.append(money("total_usd", {"gpu_h": g, "prompt_tokens": tp, "completion_tokens": tc},
                         "gpu_usd + llm_usd"))
        out.append(money("total_cpu_priced_usd", {"cpu_h": c, "prompt_tokens": tp,
                                                  "completion_tokens": tc}, "cpu_usd + llm_usd"))
    return out


def savings(rows: list[dict[str, Any]], setting: str) -> list[dict[str, Any]]:
    """``100 * (1 - EvoNav search / CARD search)`` per :data:`SAVED` quantity and CARD variant."""
    val = {(r["method"], r["part"], r["quantity"]): r for r in rows if r["setting"] == setting}
    out = []
    for name, card in SAVINGS:
        for q, base in SAVED:
            e, c = val.get(("EvoNav", "search", base)), val.get((card, "search", base))
            src = f"1 - EvoNav search {base} / {card} search {base}"
            row = _row(setting, name, "savings", q, None, "", "missing")
            if e is None or c is None or e["status"] != "ok" or c["status"] != "ok":
                row["source"] = f"missing: {src} (an input is missing)"
            elif c["value"] == 0:
                row["source"] = f"undefined: {card} search {base} is 0 (e.g. no GPU on this run)"
            else:
                row.update(value=100.0 * (1.0 - e["value"] / c["value"]), status="ok",
                           source=f"{src} = 1 - {e['value']:.6g} / {c['value']:.6g}")
            out.append(row)
    return out


def load_paper_values(path: str | Path = PAPER_VALUES) -> pd.DataFrame:
    return pd.read_csv(path, comment="#")


def build_long(root: str | Path, settings: Iterable[str], prices: Prices,
               paper: pd.DataFrame | None = None,
               params: Mapping[str, Any] | None = None) -> pd.DataFrame:
    """The long cost table (:data:`LONG_COLUMNS`) of every method part in every setting, with
    the search budget's rows (:mod:`evonav.report.cost_budget`; ``params`` give the schedules
    a run did not record and the savings by schedule)."""
    root = Path(root)
    rows: list[dict[str, Any]] = []
    for s in settings:
        part_rows: list[dict[str, Any]] = []
        for method, part, kind, folder in SOURCES:
            part_rows += measure_part(root, method, part, kind, folder, s)
        part_rows += _sum_parts(part_rows, s, "EvoNav", EVONAV_SEARCH, "search")
        part_rows = add_money(part_rows, prices)
        brows, labels = cb.budget_rows(root, s, part_rows, params, _row)
        for r in part_rows:  # the budget each search part was run under
            if r["part"] != "final evaluation":
                r["budget"] = labels.get(r["method"], "")
        sv = savings(part_rows, s)
        for r in sv:
            r["budget"] = "measured, " + cb.measured_label(labels)
        for r in brows:
            r["budget"] = labels.get(r["method"], "")
        sched = cb.schedule_savings(part_rows, s, params, _row)
        for r in sched:
            r["budget"] = r["part"]
        rows += part_rows + sv + brows + sched
    long = pd.DataFrame(rows)
    paper = load_paper_values() if paper is None else paper
    pv = {(r["method"], r["part"], r["quantity"]): r for _, r in paper.iterrows()}
    long["paper"] = [float(pv[k]["paper"]) if k in pv else math.nan
                     for k in zip(long["method"], long["part"], long["quantity"])]
    long["paper_unit"] = [pv[k]["unit"] if k in pv else ""
                          for k in zip(long["method"], long["part"], long["quantity"])]
    return long[list(LONG_COLUMNS)]


def headline(long: pd.DataFrame) -> dict[str, Any]:
    """Metrics for ``dvc metrics show``: search CPU/GPU-hours and totals of EvoNav and CARD,
    the savings (measured and by schedule), the budget and each method's spent fraction of it,
    per setting (NaN -> None)."""
    out: dict[str, Any] = {}
    keep = long[((long["part"] == "search") & long["method"].isin(["EvoNav", "CARD", "CARD (train anyway)", "Eureka"])
                 & long["quantity"].isin(["cpu_h", "gpu_h", "tokens", "total_usd", "total_cpu_priced_usd"]))
                | (long["part"] == "savings")
                | ((long["part"] == "budget") & long["quantity"].isin(["budget_env_steps", "spent_fraction"]))
                | long["part"].isin(list(cb.SCHEDULE_PARTS.values()))]
    short = {"budget": ".budget", **{v: f".schedule_{k}" for k, v in cb.SCHEDULE_PARTS.items()}}
    for _, r in keep.iterrows():
        key = f"{r['setting']}.{r['method'].replace(' ', '_')}{short.get(r['part'], '')}.{r['quantity']}"
        out[key] = None if not math.isfinite(r["value"]) else round(float(r["value"]), 6)
    out["missing"] = sorted({f"{r['setting']}:{r['method']}/{r['part']}"
                             for _, r in long.iterrows() if r["status"] != "ok"
                             and r["quantity"] == "trainings"})
    return out
