"""Proxy consistency over a fixed reward set, through the outcome store: rows already measured
(in the store or a read-only reuse store, e.g. the fidelity sweep's committed truth) are read, not
trained again; the rest is trained once and stored; the fixed set is scored by Stage I's Score1.
Fake trainings and evaluations (scripted q per reward) except where named."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pandas as pd
import pytest

from evonav.params import load_preset
from evonav.search import reward_set as rset
from evonav.search.fidelity import measure_stored
from evonav.search.outcome_store import OutcomeStore, measure_per_seed, recipe_key
from evonav.search.population import Individual
from evonav.stages import proxy_consistency as stage
from evonav.stages._common import with_setting
from test_report_proxy import FakeRes  # what a training returns


def _q(stage_name: str, k: int) -> float:
    """Scripted q of candidate k: stage2 falls with k, stage3 rises with k."""
    return 0.5 - 0.1 * k if stage_name == "stage2" else -0.3 + 0.1 * k


def _k(ind_id: str) -> int:
    return int(ind_id.rsplit("_", 1)[1])


def fake_train(calls: list):
    def train(cfg, pop, round_dir, ckpt):
        calls.append((cfg.stage, tuple(cfg.train_seeds), sorted(i.id for i in pop)))
        return {i.id: [FakeRes(ok=True, seed=s, env_steps=100) for s in cfg.train_seeds]
                for i in pop}
    return train


def fake_evaluate(cfg, ind, runs, folder):
    """20 episodes per seed; seed 1 one success more than seed 0 (so q differs by 0.1)."""
    q = _q(cfg.stage, _k(ind.id))
    folder.mkdir(parents=True, exist_ok=True)
    rows = []
    for r in runs:
        succ = round((0.5 + q / 2) * 20) + (1 if r.seed == 1 else 0)
        for e in range(20):
            s = e < succ
            rows.append({"seed": e, "setting": "random", "policy": ind.id, "H": cfg.human_nums[0],
                         "outcome": "success" if s else "collision", "success": s,
                         "collision": not s, "timeout": False, "steps": 100, "time_s": 25.0,
                         "nav_time_s": 20.0 if s else float("nan"), "path_length_m": 10.0,
                         "intrusion_steps": 0, "itr_pct": 0.0, "intrusion_dist_sum_m": 0.0,
                         "intrusion_dist_sqsum_m2": 0.0, "intrusion_dist_mean_m": float("nan"),
                         "min_dist_m": 1.0, "min_gap_m": 0.5, "return": 1.0,
                         "time_limit_s": 50.0, "train_seed": r.seed})
    pd.DataFrame(rows).to_csv(folder / "episodes.csv", index=False)
    return {"SR": 0.5 + q / 2, "CR": 0.5 - q / 2}, []


def _pop(n: int) -> list[Individual]:
    out = []
    for k in range(n):
        src = f"def compute_reward(inst, traj):\n    return {k}.0\n"
        out.append(Individual(id=f"r_{k}", generation=0, source=src, func_name="compute_reward",
                              operation="initial", score=1.0 - 0.1 * k))
    return out


def _params(tmp: Path, **pc) -> dict:
    p = with_setting(load_preset("smoke"), "random")
    p["proxy_consistency"] = {**p["proxy_consistency"], "bootstrap": 200,
                              "cache_dir": str(tmp / "cache"), **pc}
    return p


def test_measure_stored_reads_what_is_stored_and_trains_the_rest(tmp_path):
    p = _params(tmp_path)
    cfg2, cfg3 = stage._configs(p)
    pop = _pop(4)
    # a read-only store holds r_0 and r_1 at stage3, seeds 0 and 1, and r_2 at seed 0 only
    reuse = OutcomeStore(tmp_path / "reuse")
    measure_per_seed(cfg3, {i.id: i.source for i in pop[:2]}, reuse, tmp_path / "r0",
                     train=fake_train([]), evaluate=fake_evaluate)
    measure_per_seed(dataclasses.replace(cfg3, train_seeds=(0,)), {pop[2].id: pop[2].source},
                     reuse, tmp_path / "r0", train=fake_train([]), evaluate=fake_evaluate)
    before = {f.name for f in (tmp_path / "reuse").rglob("*.json")}
    store, calls = OutcomeStore(tmp_path / "store"), []
    meas, costs = measure_stored(cfg3, pop, store, tmp_path / "runs", reuse=[reuse],
                                 train=fake_train(calls), evaluate=fake_evaluate)
    # only what no store had: r_2 seed 1 and r_3 seeds 0, 1
    assert sorted(calls) == [("stage3", (0, 1), ["r_3"]), ("stage3", (1,), ["r_2"])]
    assert {f.name for f in (tmp_path / "reuse").rglob("*.json")} == before  # read-only
    assert len(store.rows(recipe_key(cfg3))) == 3
    m = meas.set_index("candidate")
    for k in range(4):  # q = the mean of the seeds' q: scripted q + 0.05 (seed 1's extra success)
        assert m.loc[f"r_{k}", "q"] == pytest.approx(_q("stage3", k) + 0.05, abs=1e-9)
        assert m.loc[f"r_{k}", "q_std"] == pytest.approx(0.1 / 2 ** 0.5, abs=1e-9)
        assert m.loc[f"r_{k}", "score1"] == pytest.approx(1.0 - 0.1 * k)
    c = costs.set_index(["candidate", "seed"])["reused"]
    assert c[("r_0", 0)] and c[("r_2", 0)] and not c[("r_2", 1)] and not c[("r_3", 0)]
    assert len(costs) == 8
    # a second call trains nothing and reads the same numbers
    again, costs2 = measure_stored(cfg3, pop, store, tmp_path / "runs", reuse=[reuse],
                                   train=fake_train(calls2 := []), evaluate=fake_evaluate)
    assert calls2 == [] and costs2["reused"].all()
    pd.testing.assert_series_equal(again["q"], meas["q"])


def test_stage_on_a_fixed_set_shares_the_truth(tmp_path, monkeypatch):
    """select: fidelity_set + store: the stage scores the set (patched here), reads Stage III
    rows from the reuse store and trains only Stage II; the pairs follow the scripted q."""
    monkeypatch.chdir(tmp_path)
    pop = _pop(5)
    monkeypatch.setattr(stage, "fixed_set_candidates", lambda params, which, log: list(pop))
    p = _params(tmp_path, select="fidelity_set", store=str(tmp_path / "store"),
                reuse=[str(tmp_path / "truth")])
    _, cfg3 = stage._configs(p)
    measure_per_seed(cfg3, {i.id: i.source for i in pop}, OutcomeStore(tmp_path / "truth"),
                     tmp_path / "t", train=fake_train([]), evaluate=fake_evaluate)
    calls: list = []
    res = stage.run(p, tmp_path / "out", setting="random", train=fake_train(calls),
                    evaluate=fake_evaluate)
    assert [c[0] for c in calls] == ["stage2"] * 5  # one reward at a time, Stage II only
    stats = pd.read_csv(res["files"]["stats"], dtype={"pair": str})
    rho = stats.set_index(["kind", "pair", "statistic"])["value"]
    assert rho[("unrefined", "12", "spearman")] == pytest.approx(1.0)   # Score1 and stage2 fall
    assert rho[("unrefined", "23", "spearman")] == pytest.approx(-1.0)  # stage3 rises
    m = json.loads(Path(res["files"]["metrics"]).read_text())
    assert m["finalists"] == 5 and m["select"] == "fidelity_set" and m["reused_trainings"] == 10
    pairs = pd.read_csv(res["files"]["csv"], dtype={"pair": str})
    assert pairs[pairs["kind"] == "unrefined"]["x_source"].str.startswith(
        "evonav.search.reward_set:fidelity_set").any()
    assert "fidelity set" in Path(res["files"]["md"]).read_text()


def test_fixed_set_is_scored_by_stage1s_score1(tmp_path, monkeypatch):
    """The real scorer on a tiny dataset: every reward of the fidelity set gets Score1 (or a
    failure), best first, and the ordering matches scoring the same sources directly."""
    from evonav.data.collect import collect_dataset
    from evonav.rewards.sandbox import SandboxPool
    from evonav.search.evaluate1 import DatasetEvaluator
    from evonav.search.score1 import RulesConfig

    folder = tmp_path / "ds"
    ds = collect_dataset("random", 6, 10)
    ds.save(folder)
    p = with_setting(load_preset("smoke"), "random")
    p["stage1"] = {**p["stage1"], "dataset": str(folder), "scenarios": None, "workers": 2}
    got = stage.fixed_set_candidates(p, "fidelity_set")
    assert len(got) == len(rset.FIDELITY_SET)
    scores = [i.score for i in got if i.score is not None]
    assert scores == sorted(scores, reverse=True) and len(scores) >= len(got) - 1
    # the same numbers as scoring the sources directly with Stage I's evaluator
    direct = [Individual(id=n, generation=0, source=s, func_name="compute_reward",
                         operation="initial") for n, s in rset.fidelity_set().items()]
    from evonav.data.dataset import TrajectoryDataset
    with SandboxPool(2) as pool:
        DatasetEvaluator(TrajectoryDataset.load(folder, "random"), pool,
                         RulesConfig.from_dict(p["stage1"].get("rules")))(direct)
    by_digest = {i.digest: i.score for i in direct}
    assert all(by_digest[i.digest] == i.score for i in got)
    with pytest.raises(ValueError, match="fixed set must be one of"):
        stage.fixed_set_candidates(p, "nope")
