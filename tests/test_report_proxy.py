"""Proxy consistency (evonav.report.proxy, evonav.search.fidelity, stage proxy_consistency): the
statistics against scipy on hand-built rankings, the pairs' traceability, the lineage reading, and
the stage end to end on tiny fake inputs (training and evaluation injected: nothing is trained)."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from evonav.params import load_preset
from evonav.report import proxy as px
from evonav.search.population import Individual


# ------------------------------------------------------------------ statistics vs scipy
def test_spearman_matches_scipy_and_degenerate_cases() -> None:
    rng = np.random.default_rng(3)
    x = rng.normal(size=9)
    y = x + rng.normal(scale=0.7, size=9)
    assert px.spearman(x, y) == pytest.approx(stats.spearmanr(x, y).statistic)
    # with ties
    xt, yt = [1, 1, 2, 3, 3, 4], [0.1, 0.3, 0.2, 0.5, 0.5, 0.9]
    assert px.spearman(xt, yt) == pytest.approx(stats.spearmanr(xt, yt).statistic)
    assert px.spearman([1, 2, 3, 4], [4, 3, 2, 1]) == pytest.approx(-1.0)
    assert math.isnan(px.spearman([1.0], [2.0]))
    assert math.isnan(px.spearman([1, 2, 3], [5, 5, 5]))  # constant outcome: undefined


def test_bootstrap_interval_contains_estimate_and_agrees_with_scipy() -> None:
    rng = np.random.default_rng(0)
    x = np.arange(12, dtype=float)
    y = x + rng.normal(scale=3.0, size=12)
    rho = px.spearman(x, y)
    lo, hi, valid = px.bootstrap_spearman(x, y, n_resamples=3000, seed=1)
    assert lo <= rho <= hi and valid == 3000
    ref = stats.bootstrap((x, y), lambda a, b: stats.spearmanr(a, b).statistic, paired=True,
                          vectorized=False, n_resamples=3000, method="percentile",
                          random_state=np.random.default_rng(1)).confidence_interval
    assert lo == pytest.approx(ref.low, abs=0.06) and hi == pytest.approx(ref.high, abs=0.06)
    # seeded: same seed, same interval
    assert px.bootstrap_spearman(x, y, 3000, seed=1) == (lo, hi, valid)
    # too few candidates: no interval
    assert all(math.isnan(v) for v in px.bootstrap_spearman([1, 2], [1, 2])[:2])


def test_top_k_preservation_by_hand() -> None:
    ids = ["a", "b", "c", "d", "e"]
    cheap = [5, 4, 3, 2, 1]        # order a b c d e
    dear = [4, 5, 1, 3, 2]         # order b a d e c
    assert px.top_k_preservation(cheap, dear, ids, 1) == 0.0      # a vs b
    assert px.top_k_preservation(cheap, dear, ids, 2) == 1.0      # {a,b} vs {b,a}
    assert px.top_k_preservation(cheap, dear, ids, 3) == pytest.approx(2 / 3)  # {a,b,c} vs {b,a,d}
    assert math.isnan(px.top_k_preservation(cheap, dear, ids, 6))
    # ties at the k-th place: expectation over random tie-breaks (all tied = chance k/n)
    assert px.top_k_preservation(cheap, [0, 0, 0, 0, 0], ids, 2) == pytest.approx(2 / 5)
    # dear = a ties with b for first: P(a in top1) = 1/2
    assert px.top_k_preservation(cheap, [3, 3, 1, 0, 0], ids, 1) == pytest.approx(0.5)
    # top2 of dear is {a, b} for sure: full preservation
    assert px.top_k_preservation(cheap, [3, 3, 1, 0, 0], ids, 2) == 1.0
    # brute force over every tie-break order agrees
    import itertools

    y = [2, 1, 1, 1, 0]
    orders = [p for p in itertools.permutations(range(5))
              if all(y[p[i]] >= y[p[i + 1]] for i in range(4))]
    want = np.mean([len({0, 1} & set(p[:2])) / 2 for p in orders])
    assert px.top_k_preservation(cheap, y, ids, 2) == pytest.approx(want)
    assert px.top_order([1.0, 1.0, 0.0], ["z", "y", "x"]) == ["y", "z", "x"]
    assert px.top_order([float("nan"), 0.0], ["a", "b"]) == ["b", "a"]


def _pairs(x, y, kind="unrefined", pair="12") -> pd.DataFrame:
    return pd.DataFrame({"kind": kind, "pair": pair, "candidate": [f"c{i}" for i in range(len(x))],
                         "x": x, "y": y, "x_what": "", "y_what": "",
                         "x_source": [f"src{i}" for i in range(len(x))], "y_source": ""})


def test_consistency_stats_schema_and_values() -> None:
    x = [0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2]
    y = [0.5, 0.6, 0.1, 0.4, 0.3, 0.0, 0.2, -0.1]
    pairs = pd.concat([_pairs(x, y), _pairs(y, x, pair="23"), _pairs(x[:2], y[:2], "as_refined", "23")])
    s = px.consistency_stats(pairs, top_k=3, n_resamples=500, seed=0)
    assert list(s.columns) == list(px.STAT_COLUMNS)
    assert len(s) == 3 * 4
    r = s[(s["kind"] == "unrefined") & (s["pair"] == "12") & (s["statistic"] == "spearman")].iloc[0]
    assert r["value"] == pytest.approx(stats.spearmanr(x, y).statistic)
    assert r["lo"] <= r["value"] <= r["hi"] and r["n"] == 8
    assert "0.5" in r["paper_expectation"]
    t1 = s[(s["kind"] == "unrefined") & (s["pair"] == "12") & (s["statistic"] == "top1")].iloc[0]
    assert t1["value"] == 0.0 and t1["chance"] == pytest.approx(1 / 8)  # c0 best by x, c1 by y
    t2 = s[(s["kind"] == "unrefined") & (s["pair"] == "12") & (s["statistic"] == "top2")].iloc[0]
    assert t2["value"] == 1.0
    two = s[(s["kind"] == "as_refined") & (s["statistic"] == "spearman")].iloc[0]
    assert two["n"] == 2 and "n < 3" in two["note"] and math.isnan(two["lo"])
    m = px.headline(s)
    assert m["unrefined.rho12"] == pytest.approx(round(r["value"], 4))
    assert m["unrefined.top2_12"] == 1.0 and m["as_refined.top3_23"] is None
    wide = px.stats_wide(s)
    assert len(wide) == 3 and "Spearman rho [95 % bootstrap]" in wide.columns
    assert "rho_{12}" in px.to_latex(s)


def test_pair_value_follows_its_measurement() -> None:
    """Traceability: change one candidate's measured q, the pair and the statistic follow."""
    m2 = pd.DataFrame({"candidate": ["a", "b", "c"], "score1": [0.9, 0.5, 0.1], "q": [0.3, 0.2, 0.1],
                       "folder": ["f2a", "f2b", "f2c"], "seeds": "0,1", "manifest": "stage2[0:3]"})
    m3 = m2.assign(q=[0.1, 0.2, 0.3], folder=["f3a", "f3b", "f3c"], manifest="stage3[0:3]")
    p = px.unrefined_pairs(m2, m3, "out/stage1/random/population.json")
    assert list(p.columns) == list(px.PAIR_COLUMNS) and len(p) == 6
    r = p[(p["pair"] == "23") & (p["candidate"] == "b")].iloc[0]
    assert (r["x"], r["y"]) == (0.2, 0.2) and "f3b" in r["y_source"] and "f2b" in r["x_source"]
    assert p[(p["pair"] == "12")]["x_source"].str.endswith("#a").any()
    rho = px.consistency_stats(p, n_resamples=50).query("pair == '23' and statistic == 'spearman'")
    assert rho["value"].iloc[0] == pytest.approx(-1.0)
    m3.loc[m3["candidate"] == "a", "q"] = 0.9  # a now best at stage III
    p2 = px.unrefined_pairs(m2, m3, "x")
    assert p2[(p2["pair"] == "23") & (p2["candidate"] == "a")]["y"].iloc[0] == 0.9
    rho2 = px.consistency_stats(p2, n_resamples=50).query("pair == '23' and statistic == 'spearman'")
    assert rho2["value"].iloc[0] == pytest.approx(stats.spearmanr([0.3, 0.2, 0.1], [0.9, 0.2, 0.3]).statistic)


# ------------------------------------------------------------------ fake search outputs
SRC = "def compute_reward(inst, traj):\n    return {c}\n"


def _ind(cid: str, score: float, k: int, metrics=None, parents=()) -> Individual:
    return Individual(id=cid, generation=0, source=SRC.format(c=float(k)), func_name="compute_reward",
                      operation="initial", parents=tuple(parents), score=score, metrics=metrics)


def _history(stage: str, lineages: int, q: dict[tuple[int, int], float]) -> pd.DataFrame:
    rows = []
    for (g, k), v in sorted(q.items()):
        rows.append({"round": g, "lineage": k, "id": f"{stage}-r{g:02d}-c{k:02d}", "failed": v is None,
                     "SR": None if v is None else 0.5 + v / 2, "CR": None if v is None else 0.5 - v / 2,
                     "q": v})
    return pd.DataFrame(rows)


def make_search_outputs(root: Path, setting: str = "random") -> dict:
    """Stage I population (5 candidates), Stage II (3 lineages x 2 rounds), Stage III (2 lineages)."""
    s1 = [_ind(f"s1-g01-c{k:02d}", 0.9 - 0.1 * k, k) for k in range(5)]
    d1 = root / "out" / "stage1" / setting
    d1.mkdir(parents=True)
    (d1 / "population.json").write_text(json.dumps({"candidates": [i.to_dict() for i in s1]}))
    d2 = root / "out" / "stage2" / setting
    (d2 / "rounds" / "g00").mkdir(parents=True)
    q2 = {(0, 0): 0.1, (0, 1): 0.4, (0, 2): None, (1, 0): 0.3, (1, 1): 0.2, (1, 2): 0.0}
    _history("s2", 3, q2).to_csv(d2 / "history.csv", index=False)
    r0 = [_ind(f"s2-r00-c{k:02d}", None, k, parents=(s1[k].id,)) for k in range(3)]
    (d2 / "rounds" / "g00" / "round.json").write_text(json.dumps({"candidates": [i.to_dict() for i in r0]}))
    r2 = [_ind("s2-r01-c00", None, 10, {"SR": 0.6, "CR": 0.3}), _ind("s2-r00-c01", None, 1, {"SR": 0.7, "CR": 0.3})]
    (d2 / "population.json").write_text(json.dumps({"candidates": [i.to_dict() for i in r2]}))
    d3 = root / "out" / "stage3" / setting
    (d3 / "rounds" / "g00").mkdir(parents=True)
    _history("s3", 2, {(0, 0): 0.2, (0, 1): 0.5, (1, 0): 0.6, (1, 1): 0.1}).to_csv(d3 / "history.csv", index=False)
    r30 = [_ind(f"s3-r00-c{j:02d}", None, j, parents=(r2[j].id,)) for j in range(2)]
    (d3 / "rounds" / "g00" / "round.json").write_text(json.dumps({"candidates": [i.to_dict() for i in r30]}))
    return {"s1": s1, "r2": r2, "d1": d1, "d2": d2, "d3": d3}


def test_as_refined_pairs_read_the_lineages(tmp_path: Path) -> None:
    o = make_search_outputs(tmp_path)
    pairs, notes = px.as_refined_pairs(o["d1"] / "population.json", o["d2"], o["d3"])
    assert not notes
    p12 = pairs[pairs["pair"] == "12"].set_index("candidate")
    # lineage k started from R1[k]; its outcome is its best round; a failed round counts as -1
    assert p12.loc["s1-g01-c00", "y"] == 0.3 and p12.loc["s1-g01-c01", "y"] == 0.4
    assert p12.loc["s1-g01-c02", "y"] == 0.0 and p12.loc["s1-g01-c02", "x"] == pytest.approx(0.7)
    assert "lineage 0" in p12.loc["s1-g01-c00", "y_source"] and "s2-r01-c00" in p12.loc["s1-g01-c00", "y_source"]
    p23 = pairs[pairs["pair"] == "23"].set_index("candidate")
    assert p23.loc["s2-r01-c00", "x"] == pytest.approx(0.3) and p23.loc["s2-r01-c00", "y"] == 0.6
    assert p23.loc["s2-r00-c01", "x"] == pytest.approx(0.4) and p23.loc["s2-r00-c01", "y"] == 0.5
    # a missing stage leaves its pairs out, with a note
    _, notes = px.as_refined_pairs(o["d1"] / "population.json", o["d2"], tmp_path / "nope")
    assert any("rho23" in n for n in notes)


def test_lineage_best_failed_counts_as_worst() -> None:
    h = _history("s2", 1, {(0, 0): None, (1, 0): None})
    b = px.lineage_best(h).iloc[0]
    assert b["q"] == -1.0 and b["rounds"] == "0-1"


# ------------------------------------------------------------------ the stage end to end
@dataclass
class FakeRes:
    ok: bool
    seed: int
    env_steps: int = 10
    wall_s: float = 1.0
    cpu_s: float = 1.0
    gpu_s: float = 0.0
    model_path: str | None = "m.zip"
    failure: dict | None = None
    extra: dict = field(default_factory=dict)


#: Fake outcome per (fidelity, candidate index): stage2 agrees with Score1 order, stage3 reverses.
def _q(stage: str, k: int) -> float:
    return 0.5 - 0.1 * k if stage == "stage2" else -0.2 + 0.1 * k


def fake_train(calls):
    def train(cfg, pop, round_dir, checkpoint_dir):
        calls.append((cfg.stage, cfg.train_steps, tuple(cfg.train_seeds), cfg.eval_episodes,
                      cfg.horizon_steps, [i.id for i in pop]))
        return {i.id: [FakeRes(ok=not (cfg.stage == "stage3" and i.id.endswith("c02") and s == 1), seed=s)
                       for s in cfg.train_seeds] for i in pop}
    return train


def fake_evaluate(cfg, ind, runs, folder):
    k = int(ind.id[-2:])
    q = _q(cfg.stage, k)
    folder.mkdir(parents=True, exist_ok=True)
    rows = []
    for r in runs:  # per-seed episodes: seed s shifts q by +-0.05 via one episode of 10
        n = 20
        succ = round((0.5 + q / 2) * n) + (1 if r.seed == 1 else -1)
        rows += [{"train_seed": r.seed, "H": cfg.human_nums[0], "success": i < succ,
                  "collision": i >= succ} for i in range(n)]
    pd.DataFrame(rows).to_csv(folder / "episodes.csv", index=False)
    return {"SR": 0.5 + q / 2, "CR": 0.5 - q / 2, "TR": 0.0, "NT": 10.0, "PL": 9.0, "ITR": 1.0, "SD": 0.4}, []


def test_stage_end_to_end_on_fake_inputs(tmp_path: Path, monkeypatch) -> None:
    from evonav.stages import proxy_consistency as stage

    make_search_outputs(tmp_path)
    monkeypatch.chdir(tmp_path)
    p = load_preset("smoke")
    p["proxy_consistency"] = {**p["proxy_consistency"], "finalists": 4, "bootstrap": 200,
                              "cache_dir": str(tmp_path / "cache")}
    calls: list = []
    res = stage.run(p, tmp_path / "out" / "proxy_consistency" / "random", setting="random",
                    train=fake_train(calls), evaluate=fake_evaluate)
    # the same 4 unrefined finalists (top of R1) at both fidelities, with the stages' recipes
    assert [c[0] for c in calls] == ["stage2", "stage3"]
    assert calls[0][5] == calls[1][5] == [f"s1-g01-c{k:02d}" for k in range(4)]
    pc = p["proxy_consistency"]
    assert calls[0][1:4] == (pc["stage2"]["train_steps"], (0, 1), pc["stage2"]["eval_episodes"])
    assert calls[0][4] == p["stage2"]["horizon_steps"] and calls[1][4] is None
    assert calls[1][1] == pc["stage3"]["train_steps"]
    f = {k: Path(v) for k, v in res["files"].items()}
    for k in ("csv", "stats", "measurements", "costs", "md", "tex", "figure", "metrics"):
        assert f[k].is_file(), k
    assert f["figure"].with_suffix(".pdf").is_file()
    pairs = pd.read_csv(f["csv"], dtype={"pair": str})
    assert list(pairs.columns) == list(px.PAIR_COLUMNS)
    assert set(pairs["kind"]) == {"unrefined", "as_refined"}
    s = pd.read_csv(f["stats"], dtype={"pair": str})
    rho = s.set_index(["kind", "pair", "statistic"])["value"]
    assert rho[("unrefined", "12", "spearman")] == pytest.approx(1.0)    # Score1 order kept
    assert rho[("unrefined", "23", "spearman")] == pytest.approx(-1.0)   # reversed at stage III
    assert rho[("unrefined", "12", "top1")] == 1.0 and rho[("unrefined", "23", "top1")] == 0.0
    meas = pd.read_csv(f["measurements"])
    assert set(meas["fidelity"]) == {"stage2", "stage3"} and len(meas) == 8
    assert meas["manifest"].str.startswith("stage").all()
    one = meas[(meas["fidelity"] == "stage2") & (meas["candidate"] == "s1-g01-c00")].iloc[0]
    assert one["q"] == pytest.approx(0.5) and one["q_std"] > 0 and "0:" in one["q_seeds"]
    # a candidate with one failed seed is measured on the seed that trained
    c2 = meas[(meas["fidelity"] == "stage3") & (meas["candidate"] == "s1-g01-c02")].iloc[0]
    assert c2["seeds_ok"] == 1 and c2["ok"]
    assert len(pd.read_csv(f["costs"])) == 4 * 2 * 2
    m = json.loads(f["metrics"].read_text())
    assert m["unrefined.rho12"] == pytest.approx(1.0) and "as_refined.rho12" in m
    assert m["finalists"] == 4 and "selection manifest" in m["manifest"]
    assert "0.5" in f["md"].read_text()
    assert (f["csv"].parent / "run.json").is_file()


def test_stage_needs_two_seeds_per_fidelity(tmp_path: Path, monkeypatch) -> None:
    from evonav.stages import proxy_consistency as stage

    monkeypatch.chdir(tmp_path)
    p = load_preset("smoke")
    p["proxy_consistency"]["stage3"] = {**p["proxy_consistency"]["stage3"], "train_seeds": [0]}
    with pytest.raises(ValueError, match="at least 2 seeds"):
        stage.run(p, tmp_path / "o", setting="random", train=fake_train([]), evaluate=fake_evaluate)


def test_fidelity_config_takes_the_stage_recipe() -> None:
    from evonav.search.fidelity import fidelity_config

    for name in ("smoke", "laptop", "workstation", "paper"):
        p = load_preset(name)
        pc = p["proxy_consistency"]
        c2 = fidelity_config(p, "stage2", **pc["stage2"])
        c3 = fidelity_config(p, "stage3", **pc["stage3"])
        assert (c2.algo, c2.policy, c2.horizon_steps) == (p["stage2"]["algo"], p["stage2"]["policy"],
                                                          p["stage2"]["horizon_steps"])
        assert (c3.algo, c3.policy, c3.horizon_steps) == (p["stage3"]["algo"], p["stage3"]["policy"], None)
        assert c2.rounds == c3.rounds == 1 and len(c3.human_nums) == 1
        # the laptop/smoke/paper defaults are the stages' own budgets
        assert (c2.train_steps, c2.eval_episodes) == (p["stage2"]["train_steps"], p["stage2"]["eval_episodes"])
        assert (c3.train_steps, c3.eval_episodes) == (p["stage3"]["train_steps"], p["stage3"]["eval_episodes"])
        assert len(c2.train_seeds) >= 2 and len(c3.train_seeds) >= 2
        assert pc["finalists"] <= p["stage1"]["population"] * p["stage1"]["generations"]
    with pytest.raises(ValueError, match="stage2' or 'stage3"):
        fidelity_config(load_preset("smoke"), "stage1", train_steps=1, train_seeds=[0], eval_episodes=1)


def test_measure_uses_the_refinement_training_tasks(tmp_path: Path, monkeypatch) -> None:
    """The default path builds the refinement stages' own TrainTasks and sends them through
    run_trainings (captured; all fail, so nothing is evaluated and q is the failed value)."""
    import evonav.rl.workers as workers
    from evonav.search.fidelity import fidelity_config, measure

    p = load_preset("smoke")
    cfg = fidelity_config(p, "stage3", train_steps=64, train_seeds=[0, 1], eval_episodes=2)
    seen = {}

    def fake_run(tasks, **kw):
        seen["tasks"], seen["kw"] = list(tasks), kw
        return {t.task_id: FakeRes(ok=False, seed=t.seed, failure={"message": "boom"}) for t in tasks}

    monkeypatch.setattr(workers, "run_trainings", fake_run)
    pop = [_ind("s1-g00-c00", 0.5, 0), _ind("s1-g00-c01", 0.4, 1)]
    meas, costs = measure(cfg, pop, tmp_path / "f")
    assert [t.task_id for t in seen["tasks"]] == ["s1-g00-c00-seed0", "s1-g00-c00-seed1",
                                                  "s1-g00-c01-seed0", "s1-g00-c01-seed1"]
    assert all(t.steps == 64 and t.reward["kind"] == "candidate" for t in seen["tasks"])
    assert seen["kw"]["checkpoint_dir"] == tmp_path / "f" / "checkpoints"
    assert (~meas["ok"]).all() and (meas["q"] == -1.0).all() and (meas["failure"] == "boom").all()
    assert len(costs) == 4 and not costs["ok"].any()


def test_tied_score1_is_reported_not_ranked() -> None:
    """All finalists with one Score1 (Stage I saturated): rho undefined with the reason, top-k at
    chance."""
    s = px.consistency_stats(_pairs([0.99] * 6, [0.1, 0.3, -0.2, 0.0, 0.2, 0.4]), n_resamples=100)
    r = s[s["statistic"] == "spearman"].iloc[0]
    assert math.isnan(r["value"]) and "tied at the cheaper fidelity" in r["note"]
    for k in (1, 2, 3):
        assert s[s["statistic"] == f"top{k}"]["value"].iloc[0] == pytest.approx(k / 6)


def test_select_finalists_top_and_spread() -> None:
    from evonav.stages.proxy_consistency import select_finalists

    r1 = list(range(10))
    assert select_finalists(r1, 3) == [0, 1, 2]
    assert select_finalists(r1, 4, "spread") == [0, 3, 6, 9]
    assert select_finalists(r1[:2], 4, "spread") == [0, 1]
    with pytest.raises(ValueError, match="top' or 'spread"):
        select_finalists(r1, 3, "best")
