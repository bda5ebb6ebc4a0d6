"""``scripts/snapshot_replication.py``: the replication entries' files copied from their run roots,
the searches' and entries' times, and the table rebuilt against a committed main table."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pandas as pd
import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("snap_rep", REPO / "scripts/snapshot_replication.py")
snap = importlib.util.module_from_spec(spec)
spec.loader.exec_module(snap)

STAGES = {"evonav": ("stage1", "stage2", "stage3"), "card": ("card",)}


def _params() -> dict:
    return yaml.safe_load((REPO / "params.yaml").read_text())


def _entry(root: Path, method: str, srs: dict[int, float | None], params: dict) -> None:
    rep = root / "out" / "replication" / method
    rows, tidy = [], []
    for s, sr in srs.items():
        for k, st in enumerate(STAGES[method]):
            d = rep / "runs" / f"seed{s}" / st
            d.mkdir(parents=True)
            (d / "run.json").write_text(json.dumps(
                {"stage": st, "status": "ok", "started": f"2026-12-24T1{k}:00:00", "wall_s": 60.0}))
            (d / "metrics.json").write_text(json.dumps(
                {"env_steps": 1000 * (k + 1), "train_cpu_s": 10.0 * (k + 1), "best_id": f"c{s}"}))
        if sr is None:
            rows.append({"method": method, "setting": "no_random", "search_seed": s,
                         "status": "no valid reward", "reason": "x"})
            continue
        best = rep / "runs" / f"seed{s}" / STAGES[method][-1] / "best"
        best.mkdir()
        (best / "reward.py").write_text(f"def compute_reward(inst, traj):\n    return {s}.0\n")
        rows.append({"method": method, "setting": "no_random", "search_seed": s, "status": "ok",
                     "reason": "", "SR": sr, "CR": 1 - sr, "TR": 0.0, "train_seed": 1000})
        tidy.append({"method": f"rep_{method}_s{s}", "run_key": f"k{s}", "H": 20,
                     "train_cpu_s": 100.0, "SR": sr})
    pd.DataFrame(rows).to_csv(rep / "replication.csv", index=False)
    (rep / "metrics.json").write_text(json.dumps({"method": method, "ok": len(tidy)}))
    (rep / "final").mkdir()
    pd.DataFrame(tidy).to_csv(rep / "final" / "tidy.csv", index=False)
    (rep / "run.json").write_text(json.dumps(
        {"stage": "replication", "status": "ok", "started": "2026-12-24T10:00:00",
         "ended": "2026-12-24T11:00:00", "wall_s": 3600.0, "cpu_s": 50.0, "cpu_children_s": 5.0}))
    traj = root / "data" / "trajectories" / "no_random"
    traj.mkdir(parents=True, exist_ok=True)
    (traj / "run.json").write_text(json.dumps(
        {"stage": "collect", "status": "ok", "started": "2026-12-24T09:59:00", "wall_s": 30.0,
         "cpu_s": 29.0}))
    (root / "params.yaml").write_text(yaml.safe_dump(params))


def _main(folder: Path) -> None:
    folder.mkdir(parents=True)
    for m, srs in (("evonav", (0.8, 0.82, 0.78)), ("card", (0.7, 0.75, 0.8))):
        pd.DataFrame([{"method": m, "setting": "no_random", "H": 20, "ok": True, "SR": v,
                       "CR": 1 - v, "TR": 0.0, "train_seed": 1000 + i}
                      for i, v in enumerate(srs)]).to_csv(
            folder / f"tidy_final_{m}_no_random.csv", index=False)


def test_two_run_roots_give_one_table_with_both_spreads(tmp_path: Path) -> None:
    p = _params()
    _entry(tmp_path / "a", "evonav", {1: 0.6, 2: 0.7, 3: 0.9}, p)
    _entry(tmp_path / "b", "card", {1: 0.5, 2: None, 3: 0.7}, p)
    _main(tmp_path / "main")
    dst = tmp_path / "dst"
    assert snap.snapshot(dst, tmp_path / "main", [tmp_path / "a", tmp_path / "b"]) == ["evonav", "card"]
    for f in ("replication_evonav.csv", "metrics_replication_card.json", "tidy_replication_card.csv",
              "winner_evonav_s3.py", "winner_card_s3.py", "searches.csv", "entry_times.csv",
              "replication_table.csv", "replication_table.md", "replication_table.png",
              "metrics.json", "params.yaml", "tables.md"):
        assert (dst / f).is_file(), f
    assert not (dst / "winner_card_s2.py").exists()  # that search found no valid reward
    s = pd.read_csv(dst / "searches.csv")
    assert len(s) == 3 * 3 + 3 * 1 and set(s["stage"]) == {"stage1", "stage2", "stage3", "card"}
    times = pd.read_csv(dst / "entry_times.csv")
    ev = times[times["run"] == "replication@evonav"].iloc[0]
    # trainings: the searches' (10 + 20 + 30 per seed) and the final's (100 per winner)
    assert ev["training_cpu_s"] == pytest.approx(3 * 60 + 3 * 100)
    assert ev["cpu_s"] == pytest.approx(55.0)
    assert (times["run"] == "dataset (no_random)").sum() == 2  # one per run root
    t = pd.read_csv(dst / "replication_table.csv")
    sr = t[t["metric"] == "SR"].set_index("method")
    assert sr.loc["evonav", "search_mean"] == pytest.approx((0.6 + 0.7 + 0.9) / 3)
    assert sr.loc["evonav", "train_mean"] == pytest.approx(0.8)
    assert sr.loc["card", "search_n"] == 2 and sr.loc["card", "search_failed"] == 1
    assert "1 of 3" in (dst / "replication_table.md").read_text()
    md = (dst / "tables.md").read_text()
    assert "| replication@evonav | dataset (no_random), replication@evonav | 60.5 |" in md
    assert "| evonav | 3 | stage1 stage2 stage3 | 3.0 | 6,000 | 60 | c3 |" in md


def test_a_run_root_with_another_protocol_is_refused(tmp_path: Path) -> None:
    p = _params()
    _entry(tmp_path / "a", "evonav", {1: 0.6, 2: 0.7}, p)
    q = {**p, "final_eval": {**p["final_eval"], "episodes": 7}}
    _entry(tmp_path / "b", "card", {1: 0.5}, q)
    _main(tmp_path / "main")
    with pytest.raises(SystemExit, match="final_eval"):
        snap.snapshot(tmp_path / "dst", tmp_path / "main", [tmp_path / "a", tmp_path / "b"])


def test_no_entry_is_refused(tmp_path: Path) -> None:
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "params.yaml").write_text(yaml.safe_dump(_params()))
    with pytest.raises(SystemExit, match="no out/replication"):
        snap.snapshot(tmp_path / "dst", tmp_path / "main", [tmp_path / "a"])
