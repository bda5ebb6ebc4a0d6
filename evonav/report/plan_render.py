"""Text and JSON of ``evonav plan`` (:mod:`evonav.report.plan`): one table row per stage and a
total line, then the notes and the rates the estimates used (each with its kind and source)."""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

from evonav.report.plan import StagePlan, total
from evonav.report.plan_model import Machine
from evonav.report.plan_rates import RATES_FILE, Rates

COLUMNS = (("stage", "stage"), ("runs", "runs"), ("trainings", "trainings"),
           ("env_steps", "env-steps"), ("eval_episodes", "eval episodes"),
           ("llm_calls", "LLM calls"), ("llm_calls_max", "(max)"), ("cpu_h", "CPU-h*"),
           ("gpu_h", "GPU-h*"), ("wall_h", "wall h*"))


def _hours(h: float) -> str:
    if math.isnan(h):
        return "?"
    return f"{h:,.2f}" if h < 100 else f"{h:,.0f}"


def _cell(key: str, v: Any) -> str:
    if key == "stage":
        return str(v)
    if key in ("cpu_h", "gpu_h", "wall_h"):
        return _hours(float(v))
    if key == "llm_calls_max":
        return f"({int(v):,})"
    return f"{int(v):,}"


def header(params: Mapping[str, Any], source: str, machine: Machine) -> list[str]:
    """The lines above the table: preset, machine, proposer."""
    llm = dict(params.get("llm") or {})
    kind = str(llm.get("proposer", "offline"))
    who = (f"openai-compatible server, model {llm.get('model')} at {llm.get('base_url')}"
           if kind == "openai" else f"offline ({llm.get('offline_library') or 'expert'} library, no model)")
    gpus = f"{machine.gpus} GPU" + ("s" if machine.gpus != 1 else "")
    return [f"evonav plan: preset {params.get('preset', '?')} ({source}); machine {machine.cores} "
            f"cores, {gpus} (params machine); settings {', '.join(params.get('settings') or [])}",
            f"proposer: {who}",
            "counts = what the params schedule (upper bounds: see the notes); * = ESTIMATES from "
            "the per-unit rates in evonav/report/plan_rates.csv, not measurements of this run"]


def table(plans: Sequence[StagePlan]) -> list[str]:
    """The stage table and its total line, plain text, right-aligned numbers."""
    rows = [[h for _, h in COLUMNS]]
    body = [*plans, total(plans)]
    rows += [[_cell(k, getattr(p, k)) for k, _ in COLUMNS] for p in body]
    w = [max(len(r[i]) for r in rows) for i in range(len(COLUMNS))]
    fmt = lambda r: "  ".join(c.ljust(w[i]) if i == 0 else c.rjust(w[i])  # noqa: E731
                              for i, c in enumerate(r))
    out = [fmt(rows[0]), "  ".join("-" * x for x in w)]
    out += [fmt(r) for r in rows[1:-1]]
    out += ["  ".join("-" * x for x in w), fmt(rows[-1])]
    return out


def render(params: Mapping[str, Any], plans: Sequence[StagePlan], rates: Rates, machine: Machine,
           source: str) -> str:
    """The whole printed plan."""
    t = total(plans)
    lines = header(params, source, machine) + [""] + table(plans) + [""]
    days = t.wall_h / 24.0
    lines.append(f"estimated end to end: {_hours(t.wall_h)} h wall ({days:,.1f} days), "
                 f"{_hours(t.cpu_h)} CPU-h, {_hours(t.gpu_h)} GPU-h (stages one after another)")
    lines += ["", "notes:"]
    if t.gpu_h > 0:
        lines.append("  GPU-h = the trainings' GPU time added up, as the cost table counts it; "
                     "`workers` trainings share the one GPU at a time")
    if (params.get("llm") or {}).get("proposer") == "openai":
        lines.append("  the LLM server's own GPU time is not in GPU-h; its calls are in the wall "
                     "hours at the llm_call rate")
    lines += [f"  {p.stage}: {n}" for p in plans for n in p.notes]
    if rates.missing:
        lines.append("  no rate for: " + ", ".join(sorted(rates.missing)) + " (hours shown as ?)")
    lines += ["", f"rates used ({RATES_FILE.name}; measured = on this repository's machines, "
                  "derived = from measured numbers by a stated ratio, assumed = not measured):"]
    lines += [f"  {r['rate']}: {r['value']:g} {r['unit']} [{r['kind']}] {r['source']}"
              for r in rates.used_rows()]
    return "\n".join(lines) + "\n"


def as_json(params: Mapping[str, Any], plans: Sequence[StagePlan], rates: Rates,
            machine: Machine, source: str) -> dict[str, Any]:
    """The plan as one JSON-able dict (``evonav plan --json``)."""
    return {"preset": params.get("preset"), "params": source,
            "machine": {"cores": machine.cores, "gpus": machine.gpus},
            "proposer": (params.get("llm") or {}).get("proposer", "offline"),
            "estimates": "cpu_h, gpu_h, wall_h are estimates from evonav/report/plan_rates.csv",
            "stages": [p.to_dict() for p in plans], "total": total(plans).to_dict(),
            "rates": rates.used_rows(), "missing_rates": sorted(rates.missing)}


def check_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """``evonav plan --check``: planned beside recorded, one line per stage and quantity."""
    out = [f"{'stage':20s} {'quantity':14s} {'planned':>14s} {'recorded':>14s}  check"]
    out += [f"{r['stage']:20s} {r['quantity']:14s} {r['planned']:>14,d} {r['recorded']:>14,d}  "
            f"{r['check']}" for r in rows]
    out.append("= as planned; < fewer than planned (shared code or cache hits; the plan is an "
               "upper bound); > more than planned (a plan error)")
    return "\n".join(out) + "\n"


__all__ = ["render", "as_json", "table", "header", "check_table"]
