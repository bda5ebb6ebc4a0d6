"""The overview of a pipeline run: every stage's tables and figures gathered from ``out/``.

Nothing is recomputed: each :class:`Section` reads what a stage wrote (``run.json``,
``metrics.json``, its tables and figures). A stage that has not run gives a section with
``status = "missing"`` and the text "missing (stage not run)", never an error.

The issue-15 analyses are discovered by their convention (CONTRACTS15 item 3): ``out/<stage>/``
or ``out/<stage>/<setting>/`` holding ``<stage>.md`` (tables), ``<stage>*.png`` (figures) and
``metrics.json``.

Paths in a section are absolute; :func:`to_markdown` writes them relative to the overview file.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import pandas as pd

from evonav.sim.config import SETTINGS

MISSING = "missing (stage not run)"
#: Top-level folders of out/ that are per-setting (``out/<stage>/<setting>/``).
PER_SETTING = ("stage1", "stage2", "stage3", "eureka", "card", "card_trainall", "final_evonav",
               "final_eureka", "final_card")
#: Section titles of the issue-15 analyses (others: the stage name).
ANALYSIS_TITLES = {"ablation": "Stage ablation (paper Table 2)",
                   "proxy_consistency": "Proxy consistency (Stage I -> II -> III)",
                   "llm_comparison": "LLM comparison", "cost": "Cost (appendix cost table)",
                   "behaviour": "Behaviour (trajectory comparison)",
                   "replication_table": "Search-level replication (spread over search seeds)"}


@dataclass
class Section:
    """One part of the overview: ``key`` (stage, or stage/setting), ``title``, ``status``
    (``ok`` | ``missing``), ``text`` (Markdown, no images), ``figures`` (image files)."""

    key: str
    title: str
    status: str = "ok"
    text: str = ""
    figures: list[Path] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"key": self.key, "title": self.title, "status": self.status, "text": self.text,
                "figures": [str(f) for f in self.figures]}


# ----------------------------------------------------------------------------------- reading
def read_json(path: Path) -> Any:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def md_table(df: pd.DataFrame, digits: int = 3) -> str:
    """A Markdown table (floats rounded; NaN shown as –)."""
    if df is None or not len(df):
        return "(empty)"

    def f(v: Any) -> str:
        if v is None:
            return "–"
        if isinstance(v, float):
            return "–" if not math.isfinite(v) else f"{v:.{digits}g}" if abs(v) >= 1e4 else f"{v:.{digits}f}"
        return str(v).replace("|", "/").replace("\n", " ")
    cols = [str(c) for c in df.columns]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(f(v) for v in r) + " |" for r in df.itertuples(index=False)]
    return "\n".join(lines)


def demote(md: str, by: int = 2) -> str:
    """Markdown with every ATX heading ``by`` levels deeper (a stage's own ``#`` / ``##``
    headings become sub-headings of its overview section); fenced code is left alone."""
    out, fenced = [], False
    for line in md.splitlines():
        if line.lstrip().startswith("```"):
            fenced = not fenced
        if not fenced and line.startswith("#"):
            line = "#" * by + line
        out.append(line)
    return "\n".join(out)


def scalars(d: Mapping[str, Any] | None, limit: int = 40) -> pd.DataFrame:
    """The scalar entries of a metrics dict as a (key, value) table."""
    rows = [(k, v) for k, v in (d or {}).items()
            if isinstance(v, (int, float, str, bool)) or v is None][:limit]
    return pd.DataFrame(rows, columns=["metric", "value"], dtype=object)  # ints stay ints


def run_records(root: Path) -> pd.DataFrame:
    """Every stage's ``run.json`` under ``root/out`` (depth <= 2): stage, folder, status,
    preset, settings, H of the main table, wall time."""
    rows = []
    found = [*(root / "out").glob("*/run.json"), *(root / "out").glob("*/*/run.json"),
             *(root / "data/trajectories").glob("*/run.json")]
    for p in sorted(found):
        rec = read_json(p)
        if not isinstance(rec, dict):
            continue
        prm = rec.get("params") or {}
        if rec.get("stage") == "overview":
            continue
        rows.append({"stage": rec.get("stage", p.parent.name),
                     "folder": str(p.parent.relative_to(root)), "status": rec.get("status"),
                     "preset": rec.get("preset"),
                     "setting": prm.get("setting") or "", "settings": ",".join(prm.get("settings") or []),
                     "H": (prm.get("table_main") or {}).get("human_num"),
                     "wall_s": rec.get("wall_s"), "ended": rec.get("ended")})
    return pd.DataFrame(rows, columns=["stage", "folder", "status", "preset", "setting",
                                       "settings", "H", "wall_s", "ended"])


def run_facts(runs: pd.DataFrame, params: Mapping[str, Any]) -> dict[str, Any]:
    """Preset(s), settings and H stated up front: from the stages' run.json, the overview's
    own params where no stage ran."""
    presets = sorted({str(p) for p in runs["preset"].dropna()}) if len(runs) else []
    settings = sorted({s for x in runs["settings"] for s in str(x).split(",") if s}) if len(runs) else []
    hs = sorted({int(h) for h in runs["H"].dropna()}) if len(runs) else []
    return {"presets": presets or [str(params.get("preset", "?"))],
            "preset": presets[0] if len(presets) == 1 else ("mixed: " + ", ".join(presets) if presets
                                                            else str(params.get("preset", "?"))),
            "settings": settings or list(params.get("settings") or []),
            "H": hs[0] if len(hs) == 1 else (hs or (params.get("table_main") or {}).get("human_num")),
            "stages_run": int((runs["status"] == "ok").sum()) if len(runs) else 0,
            "stages_failed": sorted(runs.loc[runs["status"] != "ok", "folder"]) if len(runs) else []}


def _figs(folder: Path, patterns: Iterable[str]) -> list[Path]:
    out: list[Path] = []
    for pat in patterns:
        out += sorted(p for p in folder.glob(pat) if p.is_file())
    return list(dict.fromkeys(out))


def _missing(key: str, title: str, why: str = MISSING) -> Section:
    return Section(key, title, "missing", why)


# --------------------------------------------------------------------------------- sections
def system_section(root: Path) -> Section:
    d = read_json(root / "out/system/system.json")
    if not isinstance(d, dict):
        return _missing("system", "System")
    keep = {k: d.get(k) for k in ("cpu_model", "affinity_cpus", "mem_total_gib", "torch",
                                  "accelerator", "gpu") if k in d}
    keep.update({f"host.{k}": v for k, v in (d.get("host") or {}).items()})
    pk = d.get("packages") or {}
    keep.update({f"package.{k}": v for k, v in pk.items() if k in ("torch", "stable-baselines3", "numpy", "dvc")})
    return Section("system", "System", text=md_table(scalars(keep)))


def classical_section(root: Path) -> Section:
    f = root / "out/baselines_classical/summary.md"
    if not f.is_file():
        return _missing("baselines_classical", "Classical baselines (SF, ORCA)")
    gifs = _figs(root / "out/baselines_classical/gifs", ["*.png"])[:2]
    return Section("baselines_classical", "Classical baselines (SF, ORCA)",
                   text="Held-out `test` manifest, one deterministic evaluation per policy "
                        "(SR/CR/TR in %).\n\n" + demote(f.read_text()), figures=gifs)


def _ranking(pop: Any, cols: Sequence[str], n: int = 5) -> str:
    rk = (pop or {}).get("ranking") or []
    if not rk:
        return "(no ranking)"
    df = pd.DataFrame(rk[:n])
    return md_table(df[[c for c in cols if c in df.columns]])


def dataset_sections(root: Path, settings: Sequence[str]) -> list[Section]:
    """The Stage I dataset of each setting (``data/trajectories/<s>/stats.json`` and figure)."""
    out = []
    for s in settings:
        folder = root / "data/trajectories" / s
        st = (read_json(folder / "stats.json") or {}).get(s)
        t = f"Stage I dataset, {s}"
        if not isinstance(st, dict):
            out.append(_missing(f"collect/{s}", t))
            continue
        flat = {k: v for k, v in st.items() if not isinstance(v, dict)}
        flat.update({f"outcome.{k}": v for k, v in (st.get("outcomes") or {}).items()})
        out.append(Section(f"collect/{s}", t, text=md_table(scalars(flat)),
                           figures=_figs(folder, [f"scenario_{s}.png"])))
    return out


def search_sections(root: Path, settings: Sequence[str]) -> list[Section]:
    """Stage I, II, III and the Eureka / CARD searches, per setting."""
    spec = (("stage1", "Stage I (analytical rules)", ("rank", "id", "score", "generation"),
             ("convergence.png",), ("best_score1", "seed_score1", "crowdnav_score1", "distinct_valid",
                                    "candidates", "failed", "proposer")),
            ("stage2", "Stage II (proxy rollouts)",
             ("rank", "id", "q", "q_se", "q_lo", "q_hi", "SR", "CR", "TR", "NT", "ITR"),
             ("round_metrics.png",), ("best_id", "best_SR", "best_CR", "best_q", "best_q_se",
                                      "kept_edits", "rejected_edits", "cut_share_mean",
                                      "env_steps", "train_cpu_s", "proposer", "ranking_fallback")),
            ("stage3", "Stage III (full refinement)",
             ("rank", "id", "q", "q_se", "q_lo", "q_hi", "SR", "CR", "TR", "NT", "ITR"),
             ("round_metrics.png",), ("best_id", "best_SR", "best_CR", "best_q", "best_q_se",
                                      "kept_edits", "rejected_edits", "untrained_SR", "env_steps",
                                      "train_cpu_s", "proposer")),
            ("eureka", "Eureka search", (), ("progress.png",), ()),
            ("card", "CARD search", (), ("progress.png",), ()),
            ("card_trainall", "CARD search, trains even when TPE fails (released code)", (),
             ("progress.png",), ()))
    out = []
    for stage, title, cols, figs, keys in spec:
        for s in settings:
            folder = root / "out" / stage / s
            key, t = f"{stage}/{s}", f"{title}, {s}"
            m = read_json(folder / "metrics.json")
            if not isinstance(m, dict):
                out.append(_missing(key, t))
                continue
            mt = scalars({k: m[k] for k in keys if k in m} if keys else m, limit=15)
            text = md_table(mt)
            if cols:
                text += "\n\nRanking (best first):\n\n" + _ranking(read_json(folder / "population.json"), cols)
            sel = m.get("selection")
            if isinstance(sel, dict) and sel.get("rows"):
                text += ("\n\nCandidates taken from the previous stage (q = SR-CR there, with its "
                         f"standard error and 95 % interval); {sel.get('note', '')}:\n\n"
                         + md_table(pd.DataFrame(sel["rows"])))
            out.append(Section(key, t, text=text, figures=_figs(folder, figs)))
    return out


def final_section(root: Path, human_num: int | None) -> Section:
    """The learned rows' held-out summaries (every final-evaluation stage's summary.csv)."""
    files = sorted([*root.glob("out/baselines_learned/summary.csv"), *root.glob("out/final_*/*/summary.csv")])
    if not files:
        return _missing("final_eval", "Final evaluation (learned rows, held-out)")
    frames = [pd.read_csv(f).assign(file=str(f.relative_to(root))) for f in files]
    df = pd.concat(frames, ignore_index=True)
    if human_num is not None and (df["H"] == human_num).any():
        df = df[df["H"] == human_num]
    cols = [c for c in ("label", "setting", "H", "n_seeds", "n_failed", "SR", "SR_std", "CR",
                        "CR_std", "TR", "TR_std", "file") if c in df.columns]
    return Section("final_eval", "Final evaluation (learned rows, held-out)",
                   text="Mean and std over fresh training seeds on the held-out `test` manifest "
                        "(SR CR TR as fractions).\n\n" + md_table(df[cols]))


def main_table_section(root: Path) -> Section:
    f = root / "out/table_main/main_table.md"
    if not f.is_file():
        return _missing("table_main", "Main table (paper Table 1)")
    text = demote(f.read_text())
    claims = root / "out/table_main/claims.md"  # comparisons written from the numbers
    if claims.is_file():
        text += "\n\n" + claims.read_text()
    return Section("table_main", "Main table (paper Table 1)", text=text,
                   figures=_figs(root / "out/table_main", ["bars.png"]))


def analysis_sections(root: Path, stage: str) -> list[Section]:
    """An issue-15 analysis by its convention: ``out/<stage>/<stage>.md`` or per setting
    ``out/<stage>/<setting>/<stage>.md``, with ``<stage>*.png`` and ``metrics.json``."""
    base = root / "out" / stage
    title = ANALYSIS_TITLES.get(stage, stage.replace("_", " ").capitalize())
    folders = [base] if (base / f"{stage}.md").is_file() else sorted(
        p.parent for p in base.glob(f"*/{stage}.md"))
    if not folders:
        return [_missing(stage, title)]
    out = []
    for folder in folders:
        key = stage if folder == base else f"{stage}/{folder.name}"
        t = title if folder == base else f"{title}, {folder.name}"
        text = demote((folder / f"{stage}.md").read_text())
        m = read_json(folder / "metrics.json")
        if isinstance(m, dict):
            text += "\n\nHeadline numbers (`metrics.json`):\n\n" + md_table(scalars(m, limit=25))
        out.append(Section(key, t, text=text, figures=_figs(folder, [f"{stage}*.png"])))
    return out


def collect(root: str | Path, params: Mapping[str, Any], analyses: Sequence[str]
            ) -> tuple[dict[str, Any], list[Section]]:
    """``(facts, sections)`` of the run under ``root`` (see :func:`run_facts`)."""
    root = Path(root).resolve()
    runs = run_records(root)
    facts = run_facts(runs, params)
    settings = [s for s in SETTINGS if s in set(facts["settings"]) | {
        p.name for st in PER_SETTING for p in (root / "out" / st).glob("*") if p.is_dir()}]
    facts["settings"] = settings
    h = facts["H"] if isinstance(facts["H"], int) else None
    runs_text = (md_table(runs[["stage", "folder", "status", "preset", "settings", "H", "wall_s"]])
                 if len(runs) else "no stage has run")
    sections = [Section("run", "Run: preset, settings, H", text=runs_text), system_section(root),
                classical_section(root), *dataset_sections(root, settings),
                *search_sections(root, settings),
                final_section(root, h), main_table_section(root)]
    for a in analyses:
        sections += analysis_sections(root, a)
    return facts, sections


def to_markdown(facts: Mapping[str, Any], sections: Sequence[Section], out_path: Path,
                main_figure: Path | None = None) -> str:
    """The overview as Markdown; images linked relative to ``out_path``'s folder."""
    import os

    here = Path(out_path).resolve().parent

    def rel(p: Path) -> str:
        return os.path.relpath(Path(p).resolve(), here)
    lines = [f"# Overview of the pipeline run ({facts['preset']} preset)", "",
             f"- preset: **{facts['preset']}**", f"- settings: {', '.join(facts['settings']) or 'none'}",
             f"- H (main table and behaviour): {facts['H']}",
             f"- stages run: {facts['stages_run']}"
             + (f"; failed: {', '.join(facts['stages_failed'])}" if facts["stages_failed"] else ""),
             "- ours beside the paper's: the main table, ablation, LLM comparison and cost tables "
             "show the paper's value next to ours (in brackets or a `paper` column); a missing "
             "input shows as missing, never as zero.", ""]
    if main_figure is not None:
        lines += [f"![overview]({rel(main_figure)})", ""]
    lines += ["Contents: " + ", ".join(f"{s.title}" + (" (missing)" if s.status != "ok" else "")
                                       for s in sections), ""]
    for s in sections:
        lines += [f"## {s.title}", "", s.text.strip() or "(nothing)", ""]
        lines += [f"![{s.key}: {Path(f).name}]({rel(f)})" for f in s.figures]
        lines.append("")
    return "\n".join(lines)


__all__ = ["MISSING", "Section", "collect", "to_markdown", "run_records", "run_facts",
           "analysis_sections", "md_table"]
