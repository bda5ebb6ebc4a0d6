"""One final budget, stated (evonav.report.budget_labels): the main table and the ablation label
a row whose recorded training budget differs from the final one, with the reason its
``final_eval.methods`` entry gives, from the runs and the config; rows at the final budget keep
their plain label; the table's head states the budget and E."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from evonav.params import load_preset
from evonav.report import ablation as ab
from evonav.report import budget_labels as bl
from evonav.stages import table_main as stage
from tests.test_report_ablation import _tidy as ablation_tidy
from tests.test_table_main import _classical, _tidy

K = 800_000


def _params(dsrnn_note: str | None = "equal CPU", final_steps: int | None = None) -> dict:
    methods = {"crowdnav": {"label": "CrowdNav++", "budget_note": None},
               "dsrnn": {"label": "DS-RNN", "budget_note": dsrnn_note},
               "evonav": {"label": "EvoNav", "budget_note": None}}
    return {"preset": "test", "table_main": {"human_num": 20}, "stage3": {"train_steps": K},
            "final_eval": {"recipe": "stage3", "train_steps": final_steps, "methods": methods}}


@pytest.fixture()
def root(tmp_path: Path) -> Path:
    t = _tidy(methods=(("crowdnav", "CrowdNav++"), ("dsrnn", "DS-RNN"), ("evonav", "EvoNav")))
    t["train_steps"] = t["method"].map({"crowdnav": K, "dsrnn": 100_000, "evonav": K})
    t["episodes"] = 500
    (tmp_path / "out/baselines_learned").mkdir(parents=True)
    t.to_csv(tmp_path / "out/baselines_learned/tidy.csv", index=False)
    (tmp_path / "out/baselines_classical").mkdir(parents=True)
    _classical().to_csv(tmp_path / "out/baselines_classical/summary.csv", index=False)
    return tmp_path


def _labels(res: dict) -> dict[tuple[str, str], str]:
    long = pd.read_csv(res["files"]["csv"])
    return dict(zip(zip(long["setting"], long["method"]), long["row_label"]))


def test_fmt_steps() -> None:
    assert [bl.fmt_steps(n) for n in (1024, 50_000, 100_000, 800_000, 10**7, 4_480_000)] == \
        ["1,024", "50k", "100k", "800k", "10M", "4.48M"]


def test_main_table_labels_the_row_whose_budget_differs(root: Path) -> None:
    res = stage.run(_params(), root / "out/table_main", root=root)
    lab = _labels(res)
    assert lab[("random", "DS-RNN")] == "DS-RNN (equal CPU = 100k env-steps)"
    assert lab[("no_random", "DS-RNN")] == "DS-RNN (equal CPU = 100k env-steps)"
    assert lab[("random", "CrowdNav++")] == "CrowdNav++" and lab[("random", "EvoNav")] == "EvoNav"
    assert lab[("random", "SF")] == "SF"  # classical rows train nothing
    md = Path(res["files"]["md"]).read_text()
    assert "| DS-RNN (equal CPU = 100k env-steps) |" in md and "| CrowdNav++ |" in md
    assert "800k env-steps per training seed" in md and "E = 500 test episodes" in md
    assert "DS-RNN (equal CPU = 100k env-steps)" in Path(res["files"]["tex"]).read_text()
    assert res["metrics"]["final_budget_env_steps"] == K


def test_label_follows_the_config_and_the_runs(root: Path) -> None:
    # no note: the row still says its budget and the final one
    lab = _labels(stage.run(_params(dsrnn_note=None), root / "out/t1", root=root))
    assert lab[("random", "DS-RNN")] == "DS-RNN (100k env-steps; final budget 800k)"
    # another stated final budget: now the K rows are the ones that differ
    lab = _labels(stage.run(_params(final_steps=100_000), root / "out/t2", root=root))
    assert lab[("random", "DS-RNN")] == "DS-RNN"
    assert lab[("random", "CrowdNav++")] == "CrowdNav++ (800k env-steps; final budget 100k)"
    # a run trained at another K than its siblings shows both
    path = root / "out/baselines_learned/tidy.csv"
    t = pd.read_csv(path)
    t.loc[(t["method"] == "evonav") & (t["train_seed"] == 1002), "train_steps"] = 400_000
    t.to_csv(path, index=False)
    lab = _labels(stage.run(_params(), root / "out/t3", root=root))
    assert lab[("random", "EvoNav")] == "EvoNav (400k/800k env-steps; final budget 800k)"


def test_bad_budget_note_is_refused() -> None:
    p = _params()
    p["final_eval"]["methods"]["dsrnn"]["budget_note"] = 5
    with pytest.raises(ValueError, match="budget_note must be text or null"):
        bl.budget_notes(p)


def test_ablation_labels_a_row_trained_at_another_budget() -> None:
    t = ablation_tidy()
    t["train_steps"] = K
    t.loc[t["row"] == "stage1", "train_steps"] = 400_000
    long = ab.build_long(t, ab.load_paper_values(), 20, ["random"], list(ab.ROWS), final_steps=K)
    lab = dict(zip(long["row"], long["row_label"]))
    assert lab["stage1"] == "EvoNav (Stage I) (400k env-steps; final budget 800k)"
    assert lab["full"] == "EvoNav (Full)" and lab["crowdnav"] == "CrowdNav++"
    wide = ab.wide_text(long)
    assert "EvoNav (Stage I) (400k env-steps; final budget 800k)" in set(wide["method"])


@pytest.mark.parametrize("name", ["smoke", "laptop", "workstation", "paper"])
def test_presets_state_one_final_budget_and_power(name: str) -> None:
    """Every learned row at K3 (final_eval.train_steps null) but the laptop's and workstation's
    equal-CPU DS-RNN, E = 500 (smoke: a labelled plumbing check), 3 fresh seeds at laptop, 5 at
    workstation and paper."""
    p = load_preset(name)
    fe = p["final_eval"]
    assert fe["train_steps"] is None and bl.stated_final_budget(p) == p["stage3"]["train_steps"]
    departs = {k for k, m in fe["methods"].items() if m.get("train_steps")}
    assert departs == ({"dsrnn"} if name in ("laptop", "workstation") else set())
    assert all(fe["methods"][k].get("budget_note") for k in departs)
    if name in ("laptop", "workstation"):  # equal CPU: DS-RNN costs 4.1x per env-step at 20 humans
        k_ds, k3 = fe["methods"]["dsrnn"]["train_steps"], p["stage3"]["train_steps"]
        assert 3.9 <= k3 / k_ds <= 4.3 and p["stage3"]["algo"] == "ppo_crowd_e1"
        assert p["stage3"]["policy"] == "crowdnav_laptop_w64"  # the network the 4.1x was measured against
    assert fe["episodes"] == (500 if name != "smoke" else 2)
    assert len(fe["train_seeds"]) == {"smoke": 2, "laptop": 3, "workstation": 5, "paper": 5}[name]
