"""A half run in parts on machines that keep no ``out/``: ``scripts/snapshot_results.py --merge``
adds a run's settings (or stages) to a results folder holding others, ``scripts/restore_winners.py``
puts the committed winners back for the final stages, and :mod:`evonav.report.snapshot_table`
rebuilds the main table from the merged folder (checked against the committed pipeline table)."""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from evonav.report import claims as C
from evonav.report import snapshot_table as st

REPO = Path(__file__).resolve().parents[1]


def _load(name: str, path: Path):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


snap = _load("snap", REPO / "scripts/snapshot_results.py")
restore = _load("restore", REPO / "scripts/restore_winners.py")
write_method = _load("claims_tests", REPO / "tests/test_report_claims.py")._write_method


def _run_json(folder: Path, stage: str, started: str) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "run.json").write_text(json.dumps(
        {"stage": stage, "status": "ok", "started": started, "ended": started, "wall_s": 60.0,
         "cpu_s": 5.0}))


def _finals(root: Path, setting: str, params: dict) -> None:
    base = np.random.default_rng(len(setting)).uniform(0.3, 0.7, 60)
    rng = np.random.default_rng(7)
    write_method(root, "evonav", "EvoNav", base + 0.1, setting=setting, rng=rng, flat=True)
    cn = write_method(root, "crowdnav", "CrowdNav++", base, setting=setting, rng=rng, flat=True)
    (root / "out/baselines_learned").mkdir(parents=True, exist_ok=True)
    shutil.copyfile(cn, root / "out/baselines_learned/tidy.csv")
    _run_json(root / f"out/final_evonav/{setting}", "final_evonav", f"2026-12-2{len(setting)}T01")
    _run_json(root / "out/baselines_learned", "baselines_learned", f"2026-12-2{len(setting)}T02")
    (root / "params.yaml").write_text(yaml.safe_dump(params))


def _search(root: Path, setting: str, params: dict) -> None:
    for stage in ("stage3", "eureka", "card"):
        d = root / "out" / stage / setting
        (d / "best").mkdir(parents=True)
        (d / "best" / "reward.py").write_text(f"def compute_reward(inst, traj):\n    return 0.0  # {stage}\n")
        (d / "metrics.json").write_text(json.dumps({"env_steps": 10, "train_cpu_s": 3.0,
                                                    "proposer": "offline-expert"}))
        _run_json(d, stage, f"2026-12-23T0{len(stage)}")
    (root / "params.yaml").write_text(yaml.safe_dump(params))


def test_a_half_in_two_parts_merges_beside_the_other_setting(tmp_path):
    params = {"settings": ["no_random"], "seed": 0}
    a, b, c, dst = (tmp_path / x for x in ("a", "b", "c", "dst"))
    _finals(a, "no_random", params)
    snap.snapshot(a, dst, ["no_random"])
    before = pd.read_csv(dst / "episodes.csv.gz")
    # part 1 of the w/ random half: the searches
    _search(b, "random", {**params, "settings": ["random"]})
    copied = snap.snapshot(b, dst, ["random"], merge=True)
    assert "winner_stage3_random.py" in copied and "episodes.csv.gz" not in copied
    assert (dst / "params.yaml").read_text() == yaml.safe_dump(params)  # differs only in settings
    assert not list(dst.glob("params_*.yaml"))
    pd.testing.assert_frame_equal(pd.read_csv(dst / "episodes.csv.gz"), before)
    # part 2, on another machine: the winners put back, then the final rows
    put = restore.restore(dst, c, ["random"])
    assert [p.relative_to(c).as_posix() for p in put] == [
        "out/stage3/random/best/reward.py", "out/eureka/random/best/reward.py",
        "out/card/random/best/reward.py"]
    assert put[0].read_text() == (b / "out/stage3/random/best/reward.py").read_text()
    _finals(c, "random", {**params, "settings": ["random"]})
    snap.snapshot(c, dst, ["random"], merge=True)
    bl = pd.read_csv(dst / "tidy_baselines_learned.csv")
    assert sorted(set(bl["setting"])) == ["no_random", "random"]
    eps = pd.read_csv(dst / "episodes.csv.gz")
    assert sorted(set(eps["setting"])) == ["no_random", "random"]
    pd.testing.assert_frame_equal(eps[eps["setting"] == "no_random"].reset_index(drop=True),
                                  before.reset_index(drop=True))
    times = pd.read_csv(dst / "stage_times.csv")
    assert len(times) == 7 and list(times["started"]) == sorted(times["started"])
    data = C.load_snapshot(dst)  # both halves read paired
    assert data.paired and set(data.rows["setting"]) == {"no_random", "random"}
    block = C.render(data, ["random", "no_random"], [20], reps=500)
    assert "w/ random" in block and "w/o random" in block
    # a merge again (the same part) replaces its rows instead of adding them twice
    snap.snapshot(c, dst, ["random"], merge=True)
    assert len(pd.read_csv(dst / "episodes.csv.gz")) == len(eps)
    assert len(pd.read_csv(dst / "stage_times.csv")) == 7
    # the w/o random half re-run later: its stages' records are replaced, the w/ random ones
    # kept, and of the shared stage only the w/o random half's old run goes
    _run_json(a / "out/final_evonav/no_random", "final_evonav", "2026-12-31T05")
    _run_json(a / "out/baselines_learned", "baselines_learned", "2026-12-31T04")
    snap.snapshot(a, dst, ["no_random"], merge=True)
    times = pd.read_csv(dst / "stage_times.csv")
    assert len(times) == 7
    assert list(times.loc[times["folder"] == "out/final_evonav/no_random", "started"]) == [
        "2026-12-31T05"]
    assert list(times.loc[times["folder"] == "out/baselines_learned", "started"]) == [
        "2026-12-26T02", "2026-12-31T04"]


def test_merge_keeps_other_params_apart(tmp_path, capsys):
    a, b, dst = tmp_path / "a", tmp_path / "b", tmp_path / "dst"
    _finals(a, "no_random", {"settings": ["no_random"], "seed": 0})
    snap.snapshot(a, dst, ["no_random"])
    _search(b, "random", {"settings": ["random"], "seed": 1})
    snap.snapshot(b, dst, ["random"], merge=True)
    assert yaml.safe_load((dst / "params.yaml").read_text())["seed"] == 0
    assert yaml.safe_load((dst / "params_random.yaml").read_text())["seed"] == 1
    assert "differs from" in capsys.readouterr().out


def test_restore_refuses_a_missing_winner(tmp_path):
    (tmp_path / "f").mkdir()
    with pytest.raises(FileNotFoundError, match="no committed winner of stage3 in random"):
        restore.restore(tmp_path / "f", tmp_path / "run", ["random"])


def test_snapshot_table_rebuilds_the_committed_pipeline_table(tmp_path):
    """On a copy of the committed snapshot, the table built from the folder is the committed
    one: the same markdown, per-H summary and cells. (Written when the folder held the w/o random
    half only, whose table the table_main stage had made in the run: the two were equal; since
    the w/ random rows were merged, the committed table is this module's.)"""
    src = REPO / "docs/results/laptop-h20"
    dst = tmp_path / "h20"
    shutil.copytree(src, dst)
    res = st.build(dst, yaml.safe_load((dst / "params.yaml").read_text()))
    assert (dst / "main_table.md").read_text() == (src / "main_table.md").read_text()
    pd.testing.assert_frame_equal(pd.read_csv(dst / "per_h.csv"), pd.read_csv(src / "per_h.csv"))
    got, want = pd.read_csv(dst / "main_table.csv"), pd.read_csv(src / "main_table.csv")
    pd.testing.assert_frame_equal(got.drop(columns="source"), want.drop(columns="source"))
    assert got["source"].dropna().str.startswith(("tidy_", "classical_summary")).all()
    assert res["metrics"]["built_from"] == "snapshot"
    with pytest.raises(FileNotFoundError, match="no tidy"):
        st.build(tmp_path / "empty", {})
