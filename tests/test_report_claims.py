"""Comparison sentences generated from the numbers (evonav.report.claims): scripted per-episode
results behind tidy rows, the prose flips from "within noise" to "beats" when the difference
crosses significance, degenerate data never reads "± 0", CR is lower-is-better, the fallback to
per-seed counts says so, and the committed laptop README's block is exactly what the generator
writes from the committed snapshot (no hand-written comparison left)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from evonav.report import claims as C

REPO = Path(__file__).resolve().parents[1]


def _write_method(root: Path, key: str, label: str, p_success: np.ndarray,
                  seeds=(1000, 1001, 1002), setting: str = "random", H: int = 20, rng=None,
                  collide_rest: bool = True, flat: bool = False):
    """A final-evaluation stage's tidy.csv and its runs' eval/episodes.csv (``seed`` =
    scenario), outcomes drawn per scenario with ``p_success`` (clipped)."""
    rng = rng or np.random.default_rng(sum(map(ord, label)))
    rows = []
    for s in seeds:
        folder = f"out/final_{key}/{setting}/runs/{key}/{setting}/seed{s}"
        succ = rng.random(len(p_success)) < np.clip(p_success, 0, 1)
        coll = ~succ if collide_rest else np.zeros_like(succ)
        ep = pd.DataFrame({"seed": np.arange(len(p_success)), "setting": setting, "policy": key,
                           "H": H, "outcome": np.where(succ, "success",
                                                       np.where(coll, "collision", "timeout")),
                           "success": succ, "collision": coll, "timeout": ~succ & ~coll,
                           "train_seed": s, "method": key})
        where = root / folder if flat else root / folder / "eval"  # flat: as the protocol publishes
        where.mkdir(parents=True, exist_ok=True)
        ep.to_csv(where / "episodes.csv", index=False)
        rows.append({"method": key, "label": label, "setting": setting, "H": H, "train_seed": s,
                     "ok": True, "SR": succ.mean(), "CR": coll.mean(),
                     "TR": (~succ & ~coll).mean(), "episodes": len(p_success),
                     "run_key": f"{key}{s}", "run_folder": folder})
    tidy = root / f"out/final_{key}/{setting}/tidy.csv"
    pd.DataFrame(rows).to_csv(tidy, index=False)
    return tidy


def _block(root: Path, files, metrics=("SR",)) -> tuple[C.Outcomes, str]:
    data = C.load(files, None, root=root)
    return data, C.render(data, ["random"], [20], metrics, reps=3000)


def test_prose_changes_when_a_difference_crosses_significance(tmp_path):
    base = np.random.default_rng(0).uniform(0.2, 0.6, 300)
    texts = {}
    for case, shift in (("close", 0.0), ("far", 0.25)):
        root = tmp_path / case
        rng = np.random.default_rng(1)
        files = [_write_method(root, "evonav", "EvoNav", base + shift, rng=rng),
                 _write_method(root, "crowdnav", "CrowdNav++", base, rng=rng)]
        data, block = _block(root, files)
        assert data.paired, "per-episode tables exist: the paired statistics must be used"
        assert "paired bootstrap over the shared test scenarios" in block
        texts[case] = block
    assert "EvoNav and CrowdNav++ are within noise on SR at H = 20" in texts["close"]
    assert "beats" not in texts["close"].split("resamples")[1].replace('"Beats" is', "")
    assert "EvoNav beats CrowdNav++ on SR at H = 20 (EvoNav − CrowdNav++ +" in texts["far"]
    assert "within noise" not in texts["far"]
    assert "Highest SR at H = 20: EvoNav" in texts["far"]
    assert "it beats every other row" in texts["far"]
    assert texts["far"].startswith(C.BEGIN) and texts["far"].rstrip().endswith(C.END)


def test_loser_first_and_lower_is_better(tmp_path):
    base = np.full(200, 0.5)
    rng = np.random.default_rng(2)
    files = [_write_method(tmp_path, "evonav", "EvoNav", base - 0.3, rng=rng),
             _write_method(tmp_path, "eureka", "Eureka", base, rng=rng)]
    data, block = _block(tmp_path, files, metrics=("SR", "CR"))
    assert "Eureka beats EvoNav on SR at H = 20 (Eureka − EvoNav +" in block
    # CR: EvoNav collides more (every non-success collides): Eureka wins, lower is better
    assert "Eureka beats EvoNav on CR (lower is better) at H = 20 (Eureka − EvoNav -" in block


def test_degenerate_data_is_not_plus_minus_zero(tmp_path):
    zero = np.zeros(50)
    rng = np.random.default_rng(3)
    files = [_write_method(tmp_path, "evonav", "EvoNav", zero, rng=rng),
             _write_method(tmp_path, "crowdnav", "CrowdNav++", zero, rng=rng)]
    _, block = _block(tmp_path, files)
    assert ("EvoNav and CrowdNav++ are within noise on SR at H = 20 (EvoNav − CrowdNav++ +0.0 "
            "pts, 95 % CI n/a (all 300 episodes identical), p = 1.000)") in block
    assert "± 0" not in block


def test_missing_episode_tables_fall_back_to_counts(tmp_path):
    base = np.full(100, 0.5)
    rng = np.random.default_rng(4)
    files = [_write_method(tmp_path, "evonav", "EvoNav", base, rng=rng),
             _write_method(tmp_path, "crowdnav", "CrowdNav++", base, rng=rng)]
    run = tmp_path / "out/final_crowdnav/random/runs/crowdnav/random/seed1001"
    (run / "eval" / "episodes.csv").unlink()
    data, block = _block(tmp_path, files)
    assert not data.paired and "unpaired bootstrap from the per-seed counts" in block
    assert data.rate("EvoNav", "random", 20, "SR") == pytest.approx(
        pd.read_csv(files[0])["SR"].mean())


def test_published_run_folders_and_snapshots_are_paired(tmp_path):
    """The protocol publishes a run's episodes.csv flat in its run folder; a committed snapshot
    (scripts/snapshot_results.py) keeps them in episodes.csv.gz: both read paired, same block."""
    import importlib.util

    base = np.random.default_rng(5).uniform(0.3, 0.7, 120)
    rng = np.random.default_rng(6)
    files = [_write_method(tmp_path, "evonav", "EvoNav", base + 0.1, rng=rng, flat=True),
             _write_method(tmp_path, "crowdnav", "CrowdNav++", base, rng=rng, flat=True)]
    data, block = _block(tmp_path, files)
    assert data.paired
    spec = importlib.util.spec_from_file_location("snap", REPO / "scripts/snapshot_results.py")
    snap = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(snap)
    (tmp_path / "out/baselines_learned").mkdir(parents=True)  # where the CrowdNav++ rows live
    (tmp_path / "out/baselines_learned/tidy.csv").write_bytes(files[1].read_bytes())
    dst = tmp_path / "snapshot"
    copied = snap.snapshot(tmp_path, dst, ["random"])
    assert "episodes.csv.gz" in copied and "tidy_final_evonav_random.csv" in copied
    sdata = C.load_snapshot(dst)
    assert sdata.paired and len(sdata.rows) == len(data.rows)
    assert C.render(sdata, ["random"], [20], reps=3000).split("resamples")[1] == \
        block.split("resamples")[1]


def test_update_readme_replaces_only_the_block(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text(f"# Title\n\nbefore\n\n{C.BEGIN}\nold text\n{C.END}\n\nafter\n")
    assert C.update_readme(readme, f"{C.BEGIN}\nnew\n{C.END}\n")
    assert readme.read_text() == f"# Title\n\nbefore\n\n{C.BEGIN}\nnew\n{C.END}\n\nafter\n"
    assert not C.update_readme(readme, f"{C.BEGIN}\nnew\n{C.END}\n")
    (tmp_path / "plain.md").write_text("no block\n")
    with pytest.raises(ValueError, match="no generated-claims block"):
        C.update_readme(tmp_path / "plain.md", "x")


@pytest.mark.parametrize("name", ["laptop", "laptop-h20"])
def test_committed_laptop_readme_claims_are_generated(name):
    """The results README's comparisons are the generator's output on the committed snapshot,
    and no comparison is stated outside the block."""
    folder = REPO / "docs/results" / name
    text = (folder / "README.md").read_text()
    block = C.snapshot_block(folder)
    assert block in text, f"run: python -m evonav.report.claims docs/results/{name}"
    if (folder / C.SNAPSHOT_EPISODES).is_file():  # a snapshot with its episodes reads paired
        assert "paired bootstrap over the shared test scenarios" in block
    outside = text.replace(block, "")
    for phrase in (" beats ", "within noise", "best SR", "ahead of", "well above", "is best",
                   "the best row"):
        assert phrase not in outside, f"hand-written comparison left in the README: {phrase!r}"
