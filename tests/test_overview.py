"""Stage ``overview`` on a run folder where some stages ran and some did not: the sections of
overview.md, "missing (stage not run)" for absent ones, and every embedded figure exists."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from evonav.params import load_preset


def _png(path: Path) -> None:
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    plt.imsave(path, np.zeros((4, 4, 3)))


def _run_json(folder: Path, stage: str, preset: str = "smoke", status: str = "ok") -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "run.json").write_text(json.dumps({
        "stage": stage, "status": status, "preset": preset, "wall_s": 1.0,
        "params": {"preset": preset, "settings": ["random"], "table_main": {"human_num": 20}}}))


def _fake_run(root: Path) -> None:
    out = root / "out"
    _run_json(out / "system", "system")
    (out / "system/system.json").write_text(json.dumps({"cpu_model": "X", "affinity_cpus": 2,
                                                        "host": {"cpu_count": 2}}))
    s1 = out / "stage1/random"
    _run_json(s1, "stage1")
    (s1 / "metrics.json").write_text(json.dumps({"best_score1": 0.9, "seed_score1": 0.5}))
    (s1 / "convergence.json").write_text(json.dumps(
        [{"generation": g, "best": 0.5 + 0.1 * g, "mean": 0.4 + 0.1 * g} for g in range(3)]))
    (s1 / "population.json").write_text(json.dumps(
        {"ranking": [{"rank": 1, "id": "g1-c0", "score": 0.9, "generation": 1}]}))
    _png(s1 / "convergence.png")
    s2 = out / "stage2/random"
    _run_json(s2, "stage2")
    (s2 / "metrics.json").write_text(json.dumps({"best_id": "a", "best_SR": 0.5}))
    pd.DataFrame({"round": [0, 0, 1], "lineage": [0, 1, 0], "SR": [0.1, 0.3, 0.4]}).to_csv(
        s2 / "history.csv", index=False)
    _png(s2 / "round_metrics.png")
    tm = out / "table_main"
    _run_json(tm, "table_main")
    (tm / "main_table.md").write_text("| setting | method | SR |\n|---|---|---|\n| w/ random | EvoNav | 80 (90) |\n")
    rows = []
    for m in ("ORCA", "CrowdNav++", "EvoNav"):
        for k, met in enumerate(("SR", "CR", "TR", "NT")):
            rows.append({"setting": "random", "method": m, "metric": met, "ours": 10.0 * (k + 1),
                         "ours_std": 1.0, "paper": 20.0, "paper_std": 1.0, "status": "ok"})
    pd.DataFrame(rows).to_csv(tm / "main_table.csv", index=False)
    (tm / "claims.md").write_text("- EvoNav and ORCA are within noise on SR at H = 20 (p = 0.4).\n")
    _png(tm / "bars.png")
    b = out / "behaviour"
    _run_json(b, "behaviour")
    (b / "behaviour.md").write_text("Behaviour table\n")
    (b / "metrics.json").write_text(json.dumps({"differ_fraction": 0.25, "missing": ["evonav"]}))
    _png(b / "behaviour.png")
    ab = out / "ablation/random"  # a per-setting analysis
    _run_json(ab, "ablation")
    (ab / "ablation.md").write_text("# Ablation\n\n| row | SR |\n|---|---|\n| Full | 0.9 (0.95) |\n"
                                    "\n## random\n\nmore\n")
    (ab / "metrics.json").write_text(json.dumps({"Full.SR": 0.9}))
    _png(ab / "ablation_bars.png")
    _run_json(out / "stage3/random", "stage3", status="failed: RuntimeError: x")


def _links(md: str) -> list[str]:
    return re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)


def test_overview_gathers_present_stages_and_names_missing_ones(tmp_path):
    from evonav.stages import overview

    _fake_run(tmp_path)
    outdir = tmp_path / "out" / "overview"
    res = overview.run(load_preset("smoke"), outdir, root=tmp_path)
    md = (outdir / "overview.md").read_text()
    assert md.startswith("# Overview of the pipeline run (smoke preset)")
    head = md.split("## ")[0]
    assert "preset: **smoke**" in head and "settings: random" in head and "H (main table" in head
    assert "failed: out/stage3/random" in head
    titles = re.findall(r"^## (.+)$", md, flags=re.M)
    for t in ("Run: preset, settings, H", "System", "Classical baselines (SF, ORCA)",
              "Stage I (analytical rules), random", "Stage II (proxy rollouts), random",
              "Main table (paper Table 1)", "Stage ablation (paper Table 2), random",
              "Proxy consistency (Stage I -> II -> III)", "LLM comparison",
              "Cost (appendix cost table)", "Behaviour (trajectory comparison)"):
        assert t in titles, t
    body = {t: md.split(f"## {t}\n", 1)[1].split("\n## ", 1)[0] for t in titles}
    for t in ("Classical baselines (SF, ORCA)", "Proxy consistency (Stage I -> II -> III)",
              "LLM comparison", "Cost (appendix cost table)",
              "Stage III (full refinement), random", "Final evaluation (learned rows, held-out)"):
        assert "missing (stage not run)" in body[t], t
    for t in ("System", "Main table (paper Table 1)", "Stage ablation (paper Table 2), random",
              "Behaviour (trajectory comparison)",
              "Stage I (analytical rules), random"):
        assert "missing (stage not run)" not in body[t], t
    assert "EvoNav and ORCA are within noise" in body["Main table (paper Table 1)"]  # claims.md
    ab = body["Stage ablation (paper Table 2), random"]
    assert "0.9 (0.95)" in ab and "Full.SR" in ab
    assert "\n### Ablation\n" in ab and "\n#### random\n" in ab  # the stage's headings nest
    assert "g1-c0" in body["Stage I (analytical rules), random"]
    links = _links(md)
    assert len(links) >= 6
    for link in links:  # every embedded figure exists, relative to overview.md
        assert (outdir / link).resolve().is_file(), link
    assert "ablation_bars.png" in md and "behaviour.png" in md and "../table_main/bars.png" in md
    assert (outdir / "overview.png").is_file() and (outdir / "overview.pdf").is_file()
    m = json.loads((outdir / "metrics.json").read_text())
    assert {"cost", "llm_comparison", "proxy_consistency", "baselines_classical"} <= set(m["sections_missing"])
    assert "behaviour" not in m["sections_missing"] and m["preset"] == "smoke"
    secs = json.loads((outdir / "sections.json").read_text())["sections"]
    assert all(Path(f).is_file() for s in secs for f in s["figures"])
    assert res["facts"]["H"] == 20 and res["facts"]["settings"] == ["random"]


def test_overview_of_an_empty_run_is_all_missing(tmp_path):
    from evonav.stages import overview

    outdir = tmp_path / "out" / "overview"
    res = overview.run(load_preset("smoke"), outdir, root=tmp_path)
    assert all(s["status"] == "missing" for s in res["sections"] if s["key"] != "run")
    assert _links((outdir / "overview.md").read_text()) == ["overview.png"]
    assert (outdir / "overview.png").is_file()


def test_refresh_script_refuses_smoke_unless_asked(tmp_path):
    import importlib.util

    from evonav.stages import overview

    _fake_run(tmp_path)
    outdir = tmp_path / "out" / "overview"
    overview.run(load_preset("smoke"), outdir, root=tmp_path)
    spec = importlib.util.spec_from_file_location(
        "refresh", Path(__file__).parents[1] / "scripts" / "refresh_overview_figure.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    dst = tmp_path / "docs" / "overview.png"
    assert mod.main(["--from", str(outdir), "--to", str(dst)]) == 1 and not dst.exists()
    assert mod.main(["--from", str(outdir), "--to", str(dst), "--allow-smoke"]) == 0
    assert dst.read_bytes() == (outdir / "overview.png").read_bytes()
    assert mod.main(["--from", str(tmp_path / "nothing"), "--to", str(dst)]) == 1


@pytest.mark.parametrize("name", ["smoke", "laptop", "workstation", "paper"])
def test_every_preset_builds_the_behaviour_config(name):
    from evonav.stages.behaviour import config_from_params

    p = load_preset(name)
    cfg = config_from_params(p)
    assert cfg.human_num == p["table_main"]["human_num"] and cfg.setting == p["settings"][0]
    assert cfg.train_seed == p["final_eval"]["train_seeds"][0]
    assert set(p["overview"]["analyses"]) >= {"behaviour", "cost", "ablation"}


def test_cost_panel_reads_the_cost_table(tmp_path):
    """The cost panel reads cost.csv in the cost stage's long layout (setting, method, part,
    quantity, value, status)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from evonav.report.overview_figure import cost_panel

    f = tmp_path / "out/cost/cost.csv"
    f.parent.mkdir(parents=True)
    pd.DataFrame([{"setting": "random", "method": m, "part": "search", "quantity": q,
                   "value": v, "unit": "h", "status": "ok"}
                  for m, q, v in (("EvoNav", "cpu_h", 1.5), ("EvoNav", "gpu_h", 0.0),
                                  ("CARD", "cpu_h", 3.0), ("CARD", "gpu_h", 0.0))]).to_csv(f, index=False)
    fig = Figure()
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    cost_panel(ax, tmp_path, ["random"])
    heights = sorted(round(p.get_height(), 2) for p in ax.patches)
    assert heights == [0.0, 0.0, 1.5, 3.0]
    ax2 = fig.add_subplot(2, 1, 2)
    cost_panel(ax2, tmp_path / "nowhere", ["random"])
    assert "missing" in ax2.texts[0].get_text()
