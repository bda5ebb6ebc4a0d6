"""The main table (evonav.report.table_main, stage table_main): schema, the paper's values, missing
rows, and that every cell of ours follows the tidy rows it comes from."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from evonav.report import table_main as tm
from evonav.stages import table_main as stage


def _tidy(methods=(("crowdnav", "CrowdNav++"), ("dsrnn", "DS-RNN")), settings=("random", "no_random"),
          seeds=(1000, 1001, 1002), hs=(5, 20)) -> pd.DataFrame:
    rng = np.random.default_rng(0)
    rows = []
    for key, label in methods:
        for s in settings:
            for seed in seeds:
                for h in hs:
                    sr = float(rng.uniform(0.5, 0.9))
                    rows.append({"method": key, "label": label, "setting": s, "H": h,
                                 "train_seed": seed, "ok": True, "SR": sr, "CR": 1 - sr - 0.05,
                                 "TR": 0.05, "NT": 15.0, "PL": 20.0, "ITR": 5.0, "SD": 0.4,
                                 "episodes": 10, "run_key": f"{key}{s}{seed}",
                                 "run_folder": f"out/x/runs/{key}/{s}/seed{seed}"})
    return pd.DataFrame(rows)


def _classical() -> pd.DataFrame:
    rows = [{"setting": s, "policy": p, "H": 20, "episodes": 10, "SR": 0.6, "CR": 0.3, "TR": 0.1,
             "NT": 18.0, "PL": 17.0, "ITR": 20.0, "SD": 0.37}
            for s in ("random", "no_random") for p in ("orca", "social_force")]
    return pd.DataFrame(rows)


@pytest.fixture()
def root(tmp_path: Path) -> Path:
    (tmp_path / "out/baselines_learned").mkdir(parents=True)
    _tidy().to_csv(tmp_path / "out/baselines_learned/tidy.csv", index=False)
    (tmp_path / "out/final_evonav/random").mkdir(parents=True)
    _tidy(methods=(("evonav", "EvoNav"),), settings=("random",)).to_csv(
        tmp_path / "out/final_evonav/random/tidy.csv", index=False)
    (tmp_path / "out/baselines_classical").mkdir(parents=True)
    _classical().to_csv(tmp_path / "out/baselines_classical/summary.csv", index=False)
    return tmp_path


PARAMS = {"preset": "test", "table_main": {"human_num": 20}}


def test_paper_values_file_is_table1() -> None:
    p = tm.load_paper_values()
    assert len(p) == 14 and set(p["method"]) == set(tm.ROWS) and set(p["setting"]) == set(tm.SETTINGS)
    ev = p[(p["setting"] == "random") & (p["method"] == "EvoNav")].iloc[0]
    assert (ev["SR"], ev["SR_std"], ev["CR"], ev["SD"]) == (93.22, 0.61, 4.47, 0.42)
    assert "tab:main" in tm.PAPER_VALUES.read_text().splitlines()[0]


def test_schema_missing_rows_and_outputs(root: Path) -> None:
    res = stage.run(PARAMS, root / "out/table_main", root=root)
    long = pd.read_csv(res["files"]["csv"])
    assert list(long.columns) == list(tm.LONG_COLUMNS)
    assert len(long) == 2 * len(tm.ROWS) * len(tm.METRICS)
    status = long.groupby(["setting", "method"])["status"].first()
    assert status[("random", "EvoNav")] == "ok" and status[("no_random", "EvoNav")] == "missing"
    for m in ("Eureka", "CARD"):
        assert (status.xs(m, level="method") == "missing").all()
    miss = long[long["status"] == "missing"]
    assert miss["ours"].isna().all() and not (miss["ours"] == 0).any()
    assert long["paper"].notna().all()
    ok = long[(long["status"] == "ok") & (long["method"] == "CrowdNav++")]
    assert (ok["n_seeds"] == 3).all() and ok["source"].str.contains("tidy.csv").all()
    assert miss["n_seeds"].isna().all()
    csv_seeds = pd.read_csv(res["files"]["csv"], dtype=str)["n_seeds"].dropna()
    assert not csv_seeds.str.contains(r"\.").any()  # written as counts (3), not floats (3.0)
    md = Path(res["files"]["md"]).read_text()
    assert "missing" in md and "(93.22 ± 0.61)" in md
    assert r"\begin{tabular}" in Path(res["files"]["tex"]).read_text()
    assert Path(res["files"]["figure"]).is_file() and Path(res["files"]["figure"]).with_suffix(".pdf").is_file()
    metrics = json.loads(Path(res["files"]["metrics"]).read_text())
    assert "EvoNav.no_random" in metrics["missing_rows"] and "CrowdNav++.random.SR" in metrics


def test_cell_follows_its_runs(root: Path) -> None:
    """Change one run's SR in the tidy table: the CrowdNav++ w/ random SR cell moves by exactly
    (change / n_seeds) in percent, and no other method's cell moves."""
    out = root / "out/table_main"
    before = pd.read_csv(stage.run(PARAMS, out, root=root)["files"]["csv"])
    path = root / "out/baselines_learned/tidy.csv"
    tidy = pd.read_csv(path)
    sel = ((tidy["method"] == "crowdnav") & (tidy["setting"] == "random") & (tidy["H"] == 20)
           & (tidy["train_seed"] == 1001))
    tidy.loc[sel, "SR"] -= 0.3
    tidy.to_csv(path, index=False)
    after = pd.read_csv(stage.run(PARAMS, out, root=root)["files"]["csv"])
    key = ["setting", "method", "metric"]
    b, a = before.set_index(key)["ours"], after.set_index(key)["ours"]
    assert a[("random", "CrowdNav++", "SR")] == pytest.approx(b[("random", "CrowdNav++", "SR")] - 10.0)
    changed = (a.fillna(-1) != b.fillna(-1))
    assert changed.sum() == 1
