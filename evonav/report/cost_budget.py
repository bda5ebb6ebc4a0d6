"""The search budget in the cost table: what each method was allowed to train, what it spent, and
the EvoNav-vs-CARD savings under both readings of the budget (:mod:`evonav.search.budget`).

Rows added to the long cost table (:data:`evonav.report.cost.LONG_COLUMNS`, part ``budget``), per
setting and method (EvoNav = Stage II + III, Eureka, CARD, CARD (train anyway)):

* ``budget_env_steps`` (env-steps), ``scheduled_trainings`` (training runs, one per candidate and
  training seed), ``scheduled_env_steps``: the schedule the search stage recorded in its
  ``metrics.json`` (``budget``), or, for a run that recorded none, the one the current params
  give (its source says so);
* ``spent_trainings``, ``spent_env_steps``, ``spent_cpu_h``: the recorded trainings of the
  search (``costs.csv``; EvoNav: Stage II + III, Stage I trains nothing), and
  ``spent_fraction`` = spent / budget env-steps (percent).

The ``budget`` column of every search row names the budget mode the run was made under
(``equal budget (N env-steps)`` / ``published protocols``).

Savings by schedule (parts ``savings, equal budget (schedule)`` and ``savings, published
protocols (schedule)``), for each reading whatever the runs used: ``env_steps_savings`` =
``100 * (1 - EvoNav scheduled env-steps / CARD scheduled env-steps)`` (exact), and
``cpu_savings_est`` = the same of CPU-hours estimated as scheduled env-steps x the CPU seconds per
env-step each search measured (EvoNav: Stage I's CPU + Stage II and Stage III at their own rates),
labelled as an estimate. The measured savings (part ``savings``) are labelled with the mode the
runs used.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping

#: (method in the cost table, schedule it follows, folders whose metrics.json record it).
BUDGET_METHODS = (("EvoNav", "EvoNav", ("out/stage3/{setting}", "out/stage2/{setting}")),
                  ("Eureka", "Eureka", ("out/eureka/{setting}",)),
                  ("CARD", "CARD", ("out/card/{setting}",)),
                  ("CARD (train anyway)", "CARD", ("out/card_trainall/{setting}",)))
#: The parts whose trainings are a method's search spend (EvoNav: the trainings, not Stage I).
SPEND_PARTS = {"EvoNav": ("Stage II", "Stage III")}
BUDGET_QUANTITIES = ("budget_env_steps", "scheduled_trainings", "scheduled_env_steps",
                     "spent_trainings", "spent_env_steps", "spent_cpu_h", "spent_fraction")
UNITS = {"budget_env_steps": "steps", "scheduled_trainings": "count",
         "scheduled_env_steps": "steps", "spent_trainings": "count", "spent_env_steps": "steps",
         "spent_cpu_h": "h", "spent_fraction": "percent", "env_steps_savings": "percent",
         "cpu_savings_est": "percent"}
SCHEDULE_PARTS = {"equal": "savings, equal budget (schedule)",
                  "published": "savings, published protocols (schedule)"}


def recorded_schedule(root: Path, folders: tuple[str, ...], setting: str
                      ) -> tuple[dict[str, Any], str] | None:
    """(the ``budget`` block, its file) of the first folder whose ``metrics.json`` has one."""
    for folder in folders:
        f = root / folder.format(setting=setting) / "metrics.json"
        if f.is_file():
            b = json.loads(f.read_text()).get("budget")
            if isinstance(b, Mapping):
                return dict(b), str(f)
    return None


def _param_schedules(params: Mapping[str, Any] | None, mode: str | None = None
                     ) -> tuple[dict[str, dict[str, Any]] | None, str]:
    from evonav.search.budget import schedules

    if not params:
        return None, "no params given"
    try:
        return {k: v.to_dict() for k, v in schedules(params, mode).items()}, "params"
    except (KeyError, TypeError, ValueError) as e:
        return None, f"params give no schedule ({e})"


def _value(rows: list[dict[str, Any]], setting: str, method: str, parts: tuple[str, ...],
           q: str) -> float | None:
    got = [r for r in rows if r["setting"] == setting and r["method"] == method
           and r["part"] in parts and r["quantity"] == q]
    if len(got) != len(parts) or any(r["status"] != "ok" for r in got):
        return None
    return float(sum(r["value"] for r in got))


def budget_rows(root: Path, setting: str, rows: list[dict[str, Any]],
                params: Mapping[str, Any] | None, make_row: Any) -> tuple[list[dict[str, Any]], dict[str, str]]:
    """The ``budget`` part of every method in ``setting`` and ``{method: budget label}``.

    ``rows``: the table's counted rows so far; ``make_row(setting, method, part, quantity,
    value, source, status)``: the cost table's row constructor."""
    out: list[dict[str, Any]] = []
    labels: dict[str, str] = {}
    fallback, why = _param_schedules(params)
    for method, base, folders in BUDGET_METHODS:
        rec = recorded_schedule(root, folders, setting)
        if rec is not None:
            sch, src = rec[0], f"{rec[1]} (budget)"
        elif fallback is not None:
            sch, src = fallback[base], "params (the run recorded no budget)"
        else:
            sch, src = None, f"no recorded budget in {', '.join(folders)}; {why}"
        labels[method] = str(sch["label"]) if sch else "unknown"
        parts = SPEND_PARTS.get(method, ("search",))
        spent = {q: _value(rows, setting, method, parts, q)
                 for q in ("trainings", "env_steps", "cpu_h")}
        budget = sch.get("budget_env_steps") if sch else None
        vals = {"budget_env_steps": (budget, src),
                "scheduled_trainings": (sch["trainings"] if sch else None, src),
                "scheduled_env_steps": (sch["env_steps"] if sch else None, src)}
        spend_src = f"{method} {' + '.join(parts)} (costs.csv)"
        for q in ("trainings", "env_steps", "cpu_h"):
            vals[f"spent_{q}"] = (spent[q], spend_src)
        frac = (100.0 * spent["env_steps"] / budget
                if budget and spent["env_steps"] is not None else None)
        vals["spent_fraction"] = (frac, f"spent_env_steps / budget_env_steps ({src})")
        for q in BUDGET_QUANTITIES:
            v, s = vals[q]
            out.append(make_row(setting, method, "budget", q, v, s if v is not None else
                                f"missing: {s}", "ok" if v is not None else "missing"))
    return out, labels


def _rate(rows: list[dict[str, Any]], setting: str, method: str, part: str) -> float | None:
    """Measured CPU-hours per env-step of one part's trainings."""
    e, c = (_value(rows, setting, method, (part,), q) for q in ("env_steps", "cpu_h"))
    return c / e if e and c is not None else None


def schedule_savings(rows: list[dict[str, Any]], setting: str, params: Mapping[str, Any] | None,
                     make_row: Any) -> list[dict[str, Any]]:
    """EvoNav vs CARD (both skip settings) savings from the schedules of both budget modes."""
    from evonav.search.budget import MODES

    out = []
    stage1 = _value(rows, setting, "EvoNav", ("Stage I",), "cpu_h")
    r2, r3 = (_rate(rows, setting, "EvoNav", p) for p in ("Stage II", "Stage III"))
    for mode in MODES:
        sch, why = _param_schedules(params, mode)
        part = SCHEDULE_PARTS[mode]
        for name, card in (("EvoNav vs CARD", "CARD"),
                           ("EvoNav vs CARD (train anyway)", "CARD (train anyway)")):
            if sch is None:
                for q in ("env_steps_savings", "cpu_savings_est"):
                    out.append(make_row(setting, name, part, q, None, f"missing: {why}", "missing"))
                continue
            e, c = sch["EvoNav"], sch["CARD"]
            label = sch["CARD"]["label"]
            out.append(make_row(setting, name, part, "env_steps_savings",
                                100.0 * (1.0 - e["env_steps"] / c["env_steps"]),
                                f"{label}: 1 - EvoNav {e['env_steps']:,} / CARD {c['env_steps']:,} "
                                f"scheduled env-steps"))
            rc = _rate(rows, setting, card, "search")
            if None in (stage1, r2, r3, rc) or not rc:
                out.append(make_row(setting, name, part, "cpu_savings_est", None,
                                    "missing: a measured CPU-per-env-step rate is missing", "missing"))
                continue
            est_e = stage1 + e["parts"]["Stage II"] * r2 + e["parts"]["Stage III"] * r3
            est_c = c["env_steps"] * rc
            out.append(make_row(setting, name, part, "cpu_savings_est", 100.0 * (1.0 - est_e / est_c),
                                f"estimate, {label}: 1 - {est_e:.6g} / {est_c:.6g} CPU-h (scheduled "
                                f"env-steps x measured CPU-h per env-step; EvoNav + Stage I CPU)"))
    return out


def measured_label(labels: Mapping[str, str]) -> str:
    """The budget the measured savings were made under (EvoNav's and CARD's runs)."""
    e, c = labels.get("EvoNav", "unknown"), labels.get("CARD", "unknown")
    return e if e == c else f"mixed: EvoNav {e}, CARD {c}"


def budget_markdown(long: Any) -> list[str]:
    """Markdown lines: the budget table per setting and the savings by schedule."""
    import pandas as pd

    lines: list[str] = []
    b = long[long["part"] == "budget"]
    if len(b):
        lines += ["## Search budget (env-steps of training; scheduled = upper bound, spent = "
                  "recorded)", ""]
        rows = []
        for (s, m), g in b.groupby(["setting", "method"], sort=False):
            v = {r["quantity"]: r for _, r in g.iterrows()}
            cell = lambda q, f: "missing" if v[q]["status"] != "ok" else f.format(v[q]["value"])  # noqa: E731
            rows.append({"setting": s, "method": m, "budget mode": g["budget"].iloc[0],
                         "budget": cell("budget_env_steps", "{:,.0f}"),
                         "scheduled trainings": cell("scheduled_trainings", "{:.0f}"),
                         "scheduled env-steps": cell("scheduled_env_steps", "{:,.0f}"),
                         "spent trainings": cell("spent_trainings", "{:.0f}"),
                         "spent env-steps": cell("spent_env_steps", "{:,.0f}"),
                         "spent / budget %": cell("spent_fraction", "{:.1f}"),
                         "training CPU-h": cell("spent_cpu_h", "{:.4g}")})
        lines += [pd.DataFrame(rows).to_markdown(index=False), ""]
    sv = long[long["part"].isin(list(SCHEDULE_PARTS.values()))]
    if len(sv):
        lines += ["## Savings by schedule, both readings of the budget (EvoNav search vs CARD "
                  "search)", ""]
        lines += [pd.DataFrame([{
            "setting": r["setting"], "reading": r["part"], "comparison": r["method"],
            "quantity": r["quantity"],
            "ours %": "missing" if r["status"] != "ok" else f"{r['value']:.1f}",
            "how": r["source"]} for _, r in sv.iterrows()]).to_markdown(index=False), ""]
    return lines


def is_budget_part(part: str) -> bool:
    """A part this module adds (not a method part of the display table)."""
    return part == "budget" or part in SCHEDULE_PARTS.values()


__all__ = ["BUDGET_METHODS", "BUDGET_QUANTITIES", "SCHEDULE_PARTS", "UNITS", "recorded_schedule",
           "budget_rows", "schedule_savings", "measured_label", "budget_markdown", "is_budget_part"]
