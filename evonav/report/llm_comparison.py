"""The LLM comparison table (paper appendix, ``tab:llm_comparison``): one row per proposer
configuration plus CrowdNav++, ours beside the paper's.

SR comes from the final-evaluation protocol's tidy rows of the configuration's winner
(:func:`evonav.rl.protocol.summarize_protocol`: mean and sample std over training seeds, in
percent, at the main table's H). Tokens and cost come from the usage ledgers of the search
stages (``stage<k>/llm/usage.jsonl``): the tokens of calls a server answered in this run; when
every call was replayed from a transcript, the tokens recorded with the replayed exchanges
(``tokens_kind`` says which). Cost = the ledger's tokens at the row's ``prices`` (or ``llm.prices``,
$ per 1K tokens); 0 when no tokens were used; missing when a model has no price.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import pandas as pd

PAPER_VALUES = Path(__file__).with_name("paper_llm_comparison.csv")
COLUMNS = ("label", "model", "size", "proposer", "status", "reason", "stages", "setting", "H",
           "SR", "SR_std", "n_seeds", "n_failed", "llm_calls", "prompt_tokens",
           "completion_tokens", "tokens", "tokens_kind", "cost_usd", "winner", "sr_source",
           "tokens_source", "preset", "paper_SR")


def load_paper_values(path: str | Path = PAPER_VALUES) -> pd.DataFrame:
    return pd.read_csv(path, comment="#", dtype={"size": str})


def ledger_files(rundir: Path, stages: int) -> list[Path]:
    """The usage ledgers a search of ``stages`` stages wrote in ``rundir`` (those that exist)."""
    return [p for k in range(1, stages + 1)
            if (p := Path(rundir) / f"stage{k}" / "llm" / "usage.jsonl").is_file()]


def tokens(ledgers: Sequence[Path], prices: Mapping[str, Any] | None) -> dict[str, Any]:
    """Calls, tokens and cost over ``ledgers`` (see the module docstring for what counts)."""
    from evonav.llm.usage import UsageLedger

    recs = [r for p in ledgers for r in UsageLedger.load(p, prices=prices or None).records]
    fresh = [r for r in recs if not r.replayed]
    counted, kind = (fresh, "fresh") if fresh else (recs, "recorded (replayed)" if recs else "none")
    p = sum(r.prompt_tokens for r in counted)
    c = sum(r.completion_tokens for r in counted)
    if p + c == 0:
        cost = 0.0
    elif any(r.cost_usd is None for r in counted if r.prompt_tokens + r.completion_tokens):
        cost = math.nan  # some model has no price
    else:
        cost = float(sum(r.cost_usd or 0.0 for r in counted))
    return {"llm_calls": len(counted), "prompt_tokens": p, "completion_tokens": c,
            "tokens": p + c, "tokens_kind": kind, "cost_usd": cost,
            "tokens_source": "; ".join(str(x) for x in ledgers)}


def not_run(run: Any, status: str, reason: str, ledgers: Sequence[Path] = ()) -> dict[str, Any]:
    """The row of a configuration that did not produce a winner (``not run`` / ``failed``)."""
    d = {"label": run.label, "model": run.model_name(), "size": run.size, "proposer": run.proposer,
         "status": status, "reason": reason, "SR": math.nan, "SR_std": math.nan}
    if ledgers:
        d.update(tokens(ledgers, run.llm.get("prices")))
    return d


def _sr(tidy: pd.DataFrame, human_num: int) -> dict[str, Any]:
    from evonav.rl.protocol import summarize_protocol

    s = summarize_protocol(tidy)
    h = human_num if (s["H"] == human_num).any() else int(s["H"].max())
    r = s[s["H"] == h].iloc[0]
    return {"H": h, "SR": 100.0 * float(r["SR"]), "SR_std": 100.0 * float(r["SR_std"]),
            "n_seeds": int(r["n_seeds"]), "n_failed": int(r.get("n_failed", 0))}


def row(run: Any, tidy: pd.DataFrame, tidy_path: Path, human_num: int, ledgers: Sequence[Path],
        *, replayed: bool, prices: Mapping[str, Any], winner: str) -> dict[str, Any]:
    """The row of a configuration whose winner went through the protocol."""
    keys = ",".join(sorted(set(tidy["run_key"].astype(str))))
    return {"label": run.label, "model": run.model_name(), "size": run.size,
            "proposer": run.proposer, "status": "ok",
            "reason": f"replayed from {run.transcript}" if replayed else "",
            **_sr(tidy, human_num), **tokens(ledgers, prices), "winner": winner,
            "sr_source": f"{tidy_path} runs {keys}"}


def baseline_row(method: Any, tidy: pd.DataFrame, tidy_path: Path, human_num: int) -> dict[str, Any]:
    keys = ",".join(sorted(set(tidy["run_key"].astype(str))))
    return {"label": method.label, "model": "- (hand-designed reward)", "size": "-",
            "proposer": "-", "status": "ok", "reason": "", **_sr(tidy, human_num),
            "llm_calls": 0, "prompt_tokens": 0, "completion_tokens": 0, "tokens": 0,
            "tokens_kind": "none", "cost_usd": 0.0, "winner": method.reward,
            "sr_source": f"{tidy_path} runs {keys}", "tokens_source": "no LLM"}


def build_table(rows: Sequence[Mapping[str, Any]], paper: pd.DataFrame, *, stages: int,
                setting: str, preset: str) -> pd.DataFrame:
    """Rows in :data:`COLUMNS` order; ``paper_SR`` where the label or model names a paper row."""
    pv = {str(r["llm"]).lower(): float(r["SR"]) for _, r in paper.iterrows()}
    out = []
    for r in rows:
        d = {c: r.get(c) for c in COLUMNS}
        d.update(stages=stages, setting=setting, preset=preset)
        d["paper_SR"] = pv.get(str(r["label"]).lower(), pv.get(str(r.get("model")).lower(), math.nan))
        out.append(d)
    return pd.DataFrame(out, columns=list(COLUMNS))


def _pm(v: Any, sd: Any) -> str:
    try:
        v, sd = float(v), float(sd)
    except (TypeError, ValueError):
        return "–"
    if not math.isfinite(v):
        return "–"
    return f"{v:.1f} ± {sd:.1f}" if math.isfinite(sd) else f"{v:.1f}"


def display(table: pd.DataFrame) -> pd.DataFrame:
    """The readable table: model, size, SR ± std (paper), tokens, cost, status."""
    def num(v: Any, fmt: str) -> str:
        try:
            f = float(v)
        except (TypeError, ValueError):
            return "–"
        return fmt.format(f) if math.isfinite(f) else "–"

    return pd.DataFrame([{
        "row": r["label"], "model": r["model"], "size": r["size"] if isinstance(r["size"], str)
        else "-" if r["proposer"] == "offline" else "?",
        "SR % (ours)": _pm(r["SR"], r["SR_std"]) if r["status"] == "ok" else r["status"],
        "SR % (paper)": num(r["paper_SR"], "{:.1f}"),
        "tokens": num(r["tokens"], "{:,.0f}"), "cost $": num(r["cost_usd"], "{:.4f}"),
        "note": r["reason"] or ""} for _, r in table.iterrows()])


def to_markdown(table: pd.DataFrame, paper: pd.DataFrame) -> str:
    t = table.iloc[0] if len(table) else None
    head = (f"# LLM comparison (preset {t['preset']}, setting {t['setting']}, H = {t['H']}, "
            f"search stages 1..{t['stages']})" if t is not None else "# LLM comparison")
    return "\n".join([head, "", "SR: mean ± std over the final evaluation's training seeds on the "
                      "held-out test manifest. Paper values: appendix table tab:llm_comparison "
                      "(no std, setting not stated).", "",
                      display(table).to_markdown(index=False), "", "## The paper's table", "",
                      paper.to_markdown(index=False), ""])


def to_latex(table: pd.DataFrame) -> str:
    d = display(table)
    esc = lambda s: str(s).replace("%", "\\%").replace("_", "\\_").replace("$", "\\$").replace("&", "\\&")  # noqa: E731
    cols = ["row", "size", "SR % (ours)", "SR % (paper)", "tokens", "cost $"]
    lines = ["\\begin{tabular}{llrrrr}", "\\toprule", " & ".join(esc(c) for c in cols) + " \\\\",
             "\\midrule"]
    lines += [" & ".join(esc(r[c]) for c in cols) + " \\\\" for _, r in d.iterrows()]
    return "\n".join(lines + ["\\bottomrule", "\\end{tabular}", ""])


def plot(table: pd.DataFrame, path: str | Path) -> Path:
    """SR ± std per row that ran (bars), the paper's SR where it has one (markers); PNG + PDF."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from evonav.report.figures import _save

    fig, ax = plt.subplots(figsize=(max(4.0, 1.1 * len(table)), 3.4))
    x = range(len(table))
    ok = table["status"] == "ok"
    ax.bar([i for i in x if ok.iloc[i]], table["SR"][ok], yerr=table["SR_std"][ok].fillna(0),
           capsize=3, label="ours (mean ± std over seeds)")
    ax.scatter(list(x), table["paper_SR"], marker="D", color="C3", zorder=3, label="paper")
    for i in x:
        if not ok.iloc[i]:
            ax.text(i, 2, table["status"].iloc[i], ha="center", rotation=90, fontsize=7)
    ax.set_xticks(list(x), table["label"], rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("SR (%)")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, path)


def headline(table: pd.DataFrame) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for _, r in table.iterrows():
        if r["status"] == "ok":
            out[f"{r['label']}.SR"] = round(float(r["SR"]), 4)
            out[f"{r['label']}.tokens"] = int(r["tokens"])
    out["not_run"] = {r["label"]: r["reason"] for _, r in table.iterrows() if r["status"] != "ok"}
    return out
