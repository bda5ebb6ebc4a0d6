"""benchmarks/half_time.py: the makespan packing and the per-stage floors of a half, on a tiny
scripted snapshot folder."""

from __future__ import annotations

import sys
from pathlib import Path

import pandas as pd
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import half_time as ht  # noqa: E402


@pytest.mark.parametrize("jobs, cores, want", [
    ([], 2, 0.0), ([5.0], 2, 5.0), ([3.0, 4.0], 2, 4.0),
    ([3, 3, 2, 2, 2], 2, 6.0),          # LPT would give 7 (3+2+2 | 3+2); optimal is 6
    ([1.0] * 3, 2, 2.0), ([2.0] * 4, 1, 8.0), ([1.0] * 12, 2, 6.0),
])
def test_pack_is_the_optimal_makespan(jobs, cores, want):
    assert ht.pack(jobs, cores) == pytest.approx(want)


def _snapshot(tmp_path: Path) -> Path:
    pd.DataFrame([
        {"folder": "out/card/no_random", "stage": "card", "status": "ok", "wall_s": 430.0,
         "started": "2026-12-20T02:00:00+00:00", "cpu_s": 20.0, "training_cpu_s": 400.0},
        {"folder": "out/final_card/no_random", "stage": "final_card", "status": "ok",
         "started": "2026-12-20T03:00:00+00:00", "wall_s": 230.0, "cpu_s": 25.0, "training_cpu_s": 300.0},
        {"folder": "out/table_main_partial", "stage": "table_main", "status": "ok",
         "started": "2026-12-20T02:30:00+00:00", "wall_s": 9.0, "cpu_s": 1.0, "training_cpu_s": None},
        {"folder": "out/card/random", "stage": "card", "status": "ok",  # the other setting
         "started": "2026-12-24T02:00:00+00:00", "wall_s": 999.0, "cpu_s": 20.0, "training_cpu_s": 400.0},
    ]).to_csv(tmp_path / "stage_times.csv", index=False)
    pd.DataFrame({"stage": "card", "round": [0, 1, 2, 3], "cpu_s": [100.0] * 4,
                  "wall_s": [105.0] * 4}).to_csv(tmp_path / "costs_card_no_random.csv", index=False)
    pd.DataFrame({"method": "card", "setting": ["no_random"] * 6 + ["random"] * 2,
                  "run_key": ["a", "a", "b", "b", "c", "c", "d", "e"],
                  "train_cpu_s": [100.0] * 8, "train_wall_s": [100.0] * 8}
                 ).to_csv(tmp_path / "tidy_final_card_no_random.csv", index=False)
    return tmp_path


def test_half_table_floors(tmp_path):
    tab = ht.half_table(_snapshot(tmp_path), "no_random", 2, 1.0).set_index("stage")
    assert list(tab.index) == ["card", "final_card"]  # the partial table run is left out
    card = tab.loc["card"]
    # four sequential CARD rounds: outside = 430 - 4 x 105; jobs floor 4 x 100; 2-core 400 / 2
    assert card["outside trainings s"] == 20 and card["jobs floor s"] == 420
    assert card["2-core floor s"] == 220
    fin = tab.loc["final_card"]  # three seeds of this setting (duplicates per H dropped)
    assert fin["trainings"] == 3 and fin["outside trainings s"] == 30
    assert fin["jobs floor s"] == 230 and fin["2-core floor s"] == 180
    fast = ht.half_table(tmp_path, "no_random", 2, 2.0).set_index("stage")
    assert fast.loc["card", "jobs floor s"] == 220  # candidate trainings halved


def test_a_shared_stage_counts_once_from_the_run_of_this_half(tmp_path):
    folder = _snapshot(tmp_path)
    times = pd.read_csv(folder / "stage_times.csv")
    shared = [{"folder": "out/baselines_learned", "stage": "baselines_learned", "status": "ok",
               "started": day, "wall_s": wall, "cpu_s": 5.0, "training_cpu_s": None}
              for day, wall in (("2026-12-20T04:00:00+00:00", 111.0),
                                ("2026-12-24T04:00:00+00:00", 777.0))]
    pd.concat([times, pd.DataFrame(shared)]).to_csv(folder / "stage_times.csv", index=False)
    tab = ht.half_table(folder, "no_random", 2, 1.0)
    rows = tab[tab["stage"] == "baselines_learned"]
    assert len(rows) == 1 and rows["measured wall s"].item() == 111  # the 12-20 run's, not 12-24's
    other = ht.half_table(folder, "random", 2, 1.0)
    assert other.loc[other["stage"] == "baselines_learned", "measured wall s"].item() == 777


def test_main_prints_totals(tmp_path, capsys):
    out = tmp_path / "r.txt"
    assert ht.main([str(_snapshot(tmp_path)), "--out", str(out), "--target-h", "0.1"]) == 0
    text = capsys.readouterr().out
    assert "jobs floor: 0.18 h (over the 0.1 h target)" in text
    assert out.read_text().strip() == text.strip()
