"""Display forms of the cost table (:mod:`evonav.report.cost`): the wide text table, the
savings table, Markdown (with the search budget's sections, :mod:`evonav.report.cost_budget`),
LaTeX and the CPU/GPU-hours figure."""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd

from evonav.report import cost_budget as cb
from evonav.report.cost import SOURCES, Prices

#: Columns of the display table: (quantity, header, format).
DISPLAY = (("trainings", "trainings", "{:.0f}"), ("env_steps", "env-steps", "{:,.0f}"),
           ("cpu_h", "CPU-h", "{:.4g}"), ("gpu_h", "GPU-h", "{:.4g}"),
           ("llm_calls", "LLM calls", "{:.0f}"), ("tokens", "tokens", "{:,.0f}"),
           ("gpu_usd", "GPU $", "{:.2f}"), ("llm_usd", "LLM $", "{:.4f}"),
           ("total_usd", "total $ (GPU+LLM)", "{:.2f}"),
           ("total_cpu_priced_usd", "total $ (CPU+LLM)", "{:.4f}"))


def _cell(r: pd.Series, fmt: str) -> str:
    ours = "missing" if r["status"] != "ok" else fmt.format(r["value"])
    if isinstance(r.get("paper"), float) and math.isfinite(r["paper"]):
        return f"{ours} (paper {r['paper']:g})"
    return ours


def wide_text(long: pd.DataFrame) -> pd.DataFrame:
    """One row per setting x method x part (not savings), the :data:`DISPLAY` columns, the
    paper's value in brackets where it has one."""
    out = []
    order = ("Stage I", "Stage II", "Stage III", "search", "final evaluation")
    parts = long[long["part"].isin(order)]
    methods = list(dict.fromkeys(m for m, *_ in SOURCES))
    parts = parts.assign(_m=parts["method"].map(methods.index), _p=parts["part"].map(order.index))
    parts = parts.sort_values(["_m", "_p"], kind="stable")
    for (s, m, p), g in parts.groupby(["setting", "method", "part"], sort=False):
        by = {r["quantity"]: r for _, r in g.iterrows()}
        out.append({"setting": s, "method": m, "part": p,
                    **{h: _cell(by[q], f) for q, h, f in DISPLAY if q in by}})
    return pd.DataFrame(out)


def savings_text(long: pd.DataFrame) -> pd.DataFrame:
    sv = long[long["part"] == "savings"]
    return pd.DataFrame([{"setting": r["setting"], "comparison": r["method"],
                          "quantity": r["quantity"], "budget": r["budget"],
                          "ours %": "missing" if r["status"] != "ok" else f"{r['value']:.1f}",
                          "paper %": "" if not math.isfinite(r["paper"]) else f"{r['paper']:g}",
                          "how": r["source"]} for _, r in sv.iterrows()])


def to_markdown(long: pd.DataFrame, prices: Prices, preset: str) -> str:
    lines = [f"# Cost per method (preset {preset})", "",
             f"Prices (cost.prices): GPU {prices.gpu_per_hour} $/h, CPU {prices.cpu_per_hour} $/h, "
             f"tokens {prices.prompt_per_1m} (prompt) / {prices.completion_per_1m} (completion) $/1M. "
             "GPU and token prices are derived from the paper's cost table (tab:cost_simple); the CPU "
             "price is ours. Paper values in brackets. Every number's source file is in cost.csv.", ""]
    wide = wide_text(long)
    for s, g in wide.groupby("setting", sort=False):
        lines += [f"## {s}", "", g.drop(columns="setting").to_markdown(index=False), ""]
    lines += ["## Savings (EvoNav search vs CARD search), measured (column budget: the search "
              "budget the runs were made under)", "",
              savings_text(long).to_markdown(index=False), ""]
    return "\n".join(lines + cb.budget_markdown(long))


def _tex(v: str) -> str:
    return v.replace("$", "\\$").replace("%", "\\%").replace("_", "\\_").replace("&", "\\&")


def to_latex(long: pd.DataFrame) -> str:
    wide = wide_text(long)
    cols = [h for _, h, _ in DISPLAY if h in wide]
    out = ["\\begin{tabular}{lll" + "r" * len(cols) + "}", "\\toprule",
           " & ".join(["Setting", "Method", "Part"] + [_tex(c) for c in cols]) + " \\\\",
           "\\midrule"]
    for _, r in wide.iterrows():
        out.append(" & ".join(_tex(str(r[c])) for c in ["setting", "method", "part"] + cols)
                   + " \\\\")
    out += ["\\bottomrule", "\\end{tabular}", ""]
    return "\n".join(out)


def plot(long: pd.DataFrame, path: str | Path) -> Path:
    """CPU-hours and GPU-hours of each method part (one panel per setting); PNG + PDF."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from evonav.report.figures import _save

    settings = list(dict.fromkeys(long["setting"]))
    fig, axes = plt.subplots(1, len(settings), figsize=(6 * len(settings), 3.6), squeeze=False)
    for ax, s in zip(axes[0], settings):
        d = long[(long["setting"] == s) & long["quantity"].isin(["cpu_h", "gpu_h"])
                 & (long["part"] != "savings")
                 & ~((long["method"] == "EvoNav") & (long["part"] == "search"))]
        d = d.assign(name=d["method"] + " / " + d["part"])
        w = d.pivot_table(index="name", columns="quantity", values="value", sort=False)
        w.plot.barh(ax=ax)
        ax.set_xlabel("hours (missing parts absent)")
        ax.set_title(f"compute per method part ({s})", fontsize=9)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, path)


__all__ = ["DISPLAY", "wide_text", "savings_text", "to_markdown", "to_latex", "plot"]
