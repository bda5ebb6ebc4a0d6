"""Stage ablation (evonav.report.ablation, stage ablation): the table's schema and the paper's
values, every cell following the runs it comes from, missing rows, and the stage end to end on fake
search outputs with the protocol's training and evaluation replaced (nothing is trained) -- the
CrowdNav++ and Full rows reuse the final-evaluation cache."""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from evonav.params import load_preset
from evonav.report import ablation as ab
from evonav.search.population import Individual


def _tidy(rows=("crowdnav", "stage1", "stage1_2", "full"), seeds=(1000, 1001), hs=(5, 20)) -> pd.DataFrame:
    rng = np.random.default_rng(1)
    out = []
    for row in rows:
        for seed in seeds:
            for h in hs:
                sr = float(rng.uniform(0.5, 0.9))
                out.append({"row": row, "method": row, "label": ab.ROWS[row], "setting": "random",
                            "H": h, "train_seed": seed, "ok": True, "SR": sr, "CR": 0.9 - sr,
                            "TR": 0.1, "reward_digest": f"d{row}", "run_key": f"k{row}{seed}"})
    return pd.DataFrame(out)


def test_paper_values_are_table_2() -> None:
    p = ab.load_paper_values()
    assert list(p["row"]) == list(ab.ROWS.values())
    full = p[p["row"] == "EvoNav (Full)"].iloc[0]
    assert (full["SR"], full["CR"], full["TR"]) == (93.22, 4.47, 2.31)
    s1 = p[p["row"] == "EvoNav (Stage I)"].iloc[0]
    assert (s1["SR"], s1["SR_std"]) == (90.11, 0.60)
    # the ablation's CrowdNav++ / Full rows are Table 1's w/ random rows
    from evonav.report.table_main import load_paper_values as t1

    t = t1().set_index(["setting", "method"])
    assert t.loc[("random", "CrowdNav++"), "SR"] == p.iloc[0]["SR"]
    assert t.loc[("random", "EvoNav"), "CR"] == full["CR"]


def test_long_table_schema_and_cells_follow_runs() -> None:
    tidy = _tidy()
    long = ab.build_long(tidy, ab.load_paper_values(), 20, ["random"], list(ab.ROWS))
    assert list(long.columns) == list(ab.LONG_COLUMNS)
    assert len(long) == 4 * 3 and (long["status"] == "ok").all()
    cell = long[(long["row"] == "stage1") & (long["metric"] == "SR")].iloc[0]
    sr = tidy[(tidy["row"] == "stage1") & (tidy["H"] == 20)]["SR"]
    assert cell["ours"] == pytest.approx(sr.mean() * 100) and cell["ours_std"] == pytest.approx(sr.std() * 100)
    assert cell["run_keys"] == "kstage11000,kstage11001" and cell["n_seeds"] == 2
    assert cell["paper"] == 90.11
    # change one run's numbers: exactly that row's cell follows
    t2 = tidy.copy()
    t2.loc[(t2["row"] == "stage1") & (t2["H"] == 20) & (t2["train_seed"] == 1000), "SR"] = 0.0
    long2 = ab.build_long(t2, ab.load_paper_values(), 20, ["random"], list(ab.ROWS))
    c2 = long2[(long2["row"] == "stage1") & (long2["metric"] == "SR")].iloc[0]
    assert c2["ours"] == pytest.approx(sr.iloc[1] * 100 / 2)
    other = long2[long2["row"] != "stage1"]
    pd.testing.assert_frame_equal(other.reset_index(drop=True),
                                  long[long["row"] != "stage1"].reset_index(drop=True))
    # headline in percent, with the difference to CrowdNav++
    m = ab.headline(long)
    assert m["stage1.random.SR"] == pytest.approx(round(cell["ours"], 3))
    base = long[(long["row"] == "crowdnav") & (long["metric"] == "SR")]["ours"].iloc[0]
    assert m["full.random.SR_minus_crowdnav"] == pytest.approx(round(
        long[(long["row"] == "full") & (long["metric"] == "SR")]["ours"].iloc[0] - base, 3))
    assert m["missing_rows"] == []


def test_missing_row_shows_its_reason_not_zero() -> None:
    tidy = _tidy(rows=("crowdnav", "full"))
    long = ab.build_long(tidy, ab.load_paper_values(), 20, ["random", "no_random"], list(ab.ROWS),
                         {("random", "stage1_2"): "no out/stage2/random/population.json (run stage2)"})
    miss = long[(long["setting"] == "random") & (long["row"] == "stage1_2")]
    assert (miss["status"] == "missing").all() and miss["ours"].isna().all()
    assert "run stage2" in miss["reason"].iloc[0]
    assert (long[long["setting"] == "no_random"]["status"] == "missing").all()
    assert long[long["setting"] == "no_random"]["paper"].isna().all()  # the paper has no w/o-random ablation
    wide = ab.wide_text(long)
    assert "missing" in wide.set_index(["setting", "method"]).loc[("random", "EvoNav (Stage I+II)"), "SR"]
    tex = ab.to_latex(long, 20)
    assert r"\begin{tabular}" in tex and "EvoNav (Stage I+II) & -- & -- & --" in tex
    assert "stage1_2.random" in ab.headline(long)["missing_rows"]


# ------------------------------------------------------------------ the stage end to end
SRC = "def compute_reward(inst, traj):\n    return {c}\n"


def _ind(cid: str, c: float, **kw) -> dict:
    return Individual(id=cid, generation=0, source=SRC.format(c=c), func_name="compute_reward",
                      operation="initial", **kw).to_dict()


def make_inputs(root: Path, setting: str = "random") -> None:
    """R1 = [a, b], R2 = [c, ...], R3[0] = c's code (Stage III kept R2[0])."""
    for d, cands in (("stage1", [_ind("s1-a", 1.0, score=0.8), _ind("s1-b", 2.0, score=0.7)]),
                     ("stage2", [_ind("s2-c", 3.0, metrics={"SR": 0.5, "CR": 0.2})])):
        p = root / "out" / d / setting
        p.mkdir(parents=True)
        (p / "population.json").write_text(json.dumps({"candidates": cands}))
    best = root / "out" / "stage3" / setting / "best"
    best.mkdir(parents=True)
    (best / "reward.py").write_text(SRC.format(c=3.0))
    (best / "meta.json").write_text(json.dumps({"id": "s3-r01-c00"}))


@dataclass
class FakeRes:
    ok: bool = True
    failure: dict | None = None
    extra: dict = field(default_factory=dict)

    def to_dict(self):
        return {"env_steps": 64, "wall_s": 2.0, "cpu_s": 2.0, "gpu_s": 0.0}


def _sr(digest: str, seed: int, h: int) -> float:
    return int(hashlib.sha256(f"{digest}{seed}{h}".encode()).hexdigest()[:4], 16) / 65535


@pytest.fixture()
def fake_protocol(monkeypatch):
    import evonav.rl.protocol as proto
    from evonav.runrecord import write_json

    trained: list[str] = []

    def train(cfg, runs, log):
        trained.extend(r.task_id for r in runs)
        return {r.task_id: FakeRes() for r in runs}

    def evaluate(cfg, run, res):
        per_h = {str(h): {"SR": _sr(run.digest, run.seed, h), "CR": 0.1, "TR": 0.0, "NT": 10.0,
                          "PL": 9.0, "ITR": 1.0, "SD": 0.4, "episodes": cfg.episodes}
                 for h in cfg.human_nums}
        rec = {"key": run.key, "ok": True, "per_h": per_h, "train": res.to_dict(), "failure": None}
        write_json(run.folder / "eval" / "eval.json", rec)
        return rec

    monkeypatch.setattr(proto, "_train", train)
    monkeypatch.setattr(proto, "_evaluate", evaluate)
    return trained


def test_stage_end_to_end_reuses_the_final_eval_cache(tmp_path: Path, monkeypatch, fake_protocol) -> None:
    from evonav.stages import ablation as stage
    from evonav.stages import baselines_learned, final_evonav

    make_inputs(tmp_path)
    monkeypatch.chdir(tmp_path)
    p = load_preset("smoke")
    p["final_eval"]["cache_dir"] = str(tmp_path / "cache")
    # baselines_learned / final_evonav trained CrowdNav++ (+ DS-RNN) and EvoNav (Full) first
    baselines_learned.run(p, tmp_path / "bl")
    final_evonav.run(p, tmp_path / "fe", setting="random")
    before = list(fake_protocol)
    assert len(before) == 3 * 2
    fake_protocol.clear()
    res = stage.run(p, "out/ablation/random", setting="random")
    # only R1[0] trains; R2[0] == R3[0] share one run; CrowdNav++ and Full are cache hits
    assert len(fake_protocol) == 2 and all("evonav_stage1" in t for t in fake_protocol)
    out = tmp_path / "out" / "ablation" / "random"
    for f in ("ablation.csv", "ablation.md", "ablation.tex", "ablation.png", "ablation.pdf",
              "metrics.json", "tidy.csv", "summary.csv", "run.json", "rewards.json"):
        assert (out / f).is_file(), f
    assert (out / "rewards" / "stage1_best.py").read_text() == SRC.format(c=1.0)     # R1[0]
    assert (out / "rewards" / "stage1_2_best.py").read_text() == SRC.format(c=3.0)   # R2[0]
    long = pd.read_csv(out / "ablation.csv")
    assert list(long.columns) == list(ab.LONG_COLUMNS) and (long["status"] == "ok").all()
    tidy = pd.read_csv(out / "tidy.csv")
    assert set(tidy["row"]) == set(ab.ROWS) and (tidy["H"].isin([5, 20])).all()
    a, b = (tidy[tidy["row"] == r].set_index(["train_seed", "H"])["run_key"] for r in ("stage1_2", "full"))
    pd.testing.assert_series_equal(a, b)  # shared runs
    assert set(tidy[tidy["row"] == "stage1_2"]["shared_with"]) == {"evonav"}
    # every cell = mean over its runs' SR at H=20, in percent, naming those runs' keys
    for row in ab.ROWS:
        t = tidy[(tidy["row"] == row) & (tidy["H"] == 20)]
        cell = long[(long["row"] == row) & (long["metric"] == "SR")].iloc[0]
        assert cell["ours"] == pytest.approx(t["SR"].mean() * 100)
        assert cell["run_keys"] == ",".join(sorted(t["run_key"]))
        expect = [_sr(d, s, 20) for d, s in zip(t["reward_digest"], t["train_seed"])]
        assert cell["ours"] == pytest.approx(np.mean(expect) * 100)
    fe = pd.concat([pd.read_csv(tmp_path / d / "tidy.csv") for d in ("bl", "fe")])
    assert set(tidy[tidy["row"].isin(["crowdnav", "full"])]["run_key"]) <= set(fe["run_key"])
    crowd = tidy[tidy["row"] == "crowdnav"]
    assert set(crowd["reward"]) == {"builtin:crowdnav"}
    m = json.loads((out / "metrics.json").read_text())
    assert m["missing_rows"] == [] and "stage1.random.SR" in m
    assert res["rewards"]["stage1"]["id"] == "s1-a" and res["rewards"]["stage1_2"]["id"] == "s2-c"


def test_stage_missing_input_and_bad_h(tmp_path: Path, monkeypatch, fake_protocol) -> None:
    from evonav.stages import ablation as stage

    make_inputs(tmp_path)
    (tmp_path / "out" / "stage2" / "random" / "population.json").unlink()
    monkeypatch.chdir(tmp_path)
    p = load_preset("smoke")
    p["final_eval"]["cache_dir"] = str(tmp_path / "cache")
    stage.run(p, "out/ablation/random", setting="random")
    long = pd.read_csv(tmp_path / "out" / "ablation" / "random" / "ablation.csv")
    miss = long[long["row"] == "stage1_2"]
    assert (miss["status"] == "missing").all() and "stage2" in miss["reason"].iloc[0]
    assert (long[long["row"] != "stage1_2"]["status"] == "ok").all()
    p["ablation"] = {**p["ablation"], "human_num": 15}
    with pytest.raises(ValueError, match="not evaluated by the protocol"):
        stage.run(p, "out/ablation/random", setting="random")
    p["ablation"] = {**p["ablation"], "human_num": 20, "rows": ["crowdnav", "stage9"]}
    with pytest.raises(ValueError, match="unknown row"):
        stage.run(p, "out/ablation/random", setting="random")


def test_every_preset_builds_the_ablation_config() -> None:
    from evonav.rl.protocol import config_from_params

    for name in ("smoke", "laptop", "workstation", "paper"):
        p = load_preset(name)
        a = p["ablation"]
        assert a["human_num"] in config_from_params(p).human_nums, name
        assert a["human_num"] == p["table_main"]["human_num"], name
        assert set(a["rows"]) <= set(ab.ROWS) and Path(a["paper_values"]).name == "paper_ablation.csv"
        assert not math.isnan(ab.load_paper_values(a["paper_values"])["SR"].sum())
