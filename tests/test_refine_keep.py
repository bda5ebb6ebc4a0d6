"""The keep rule of the refinement lineages (evonav.search.keep, evonav.search.paired): an edit is
kept only when its paired gain over its parent exceeds the noise; the ranking carries its
uncertainty to the next stage (evonav.search.uncertainty)."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from evonav.rewards.builtin import SEED_REWARD_SOURCE
from evonav.search.keep import KeepRule, judge, ranking_pool, walk
from evonav.search.paired import EpisodeScores, paired_diff, read_scores
from evonav.search.population import Individual
from evonav.search.refine import RefineConfig, RefineSearch
from evonav.search.uncertainty import ranking_rows, selection_report
from tests.test_refine import FakeTrainer, ScriptedRefiner

N = 50
OUT = {1.0: "success", -1.0: "collision", 0.0: "timeout"}


def _scores(vals, seed0=200_000, train_seed=0) -> EpisodeScores:
    return EpisodeScores(H=5, scores={(train_seed, seed0 + i): float(v) for i, v in enumerate(vals)})


def _ind(id_, vals, source=None) -> Individual:
    """A measured version whose per-episode scores are ``vals`` (+1 success, -1 collision)."""
    v = np.asarray(vals, float)
    ind = Individual(id=id_, generation=0, source=source or f"# {id_}\n" + SEED_REWARD_SOURCE,
                     func_name="compute_reward", operation="refine",
                     metrics={"SR": float((v == 1).mean()), "CR": float((v == -1).mean()),
                              "TR": float((v == 0).mean())})
    ind.extra["scores"] = _scores(vals).to_dict()
    return ind


PARENT = [1.0] * 25 + [-1.0] * 25          # q = 0


def test_a_gain_inside_the_noise_is_rejected():
    rng = np.random.default_rng(0)
    child = [float(x) for x in rng.choice([1.0, -1.0], N)]   # unrelated to the parent
    child[:5] = [1.0] * 5
    c, p = _ind("c", child), _ind("p", PARENT)
    d = paired_diff(_scores(child), _scores(PARENT))
    assert 0 < d.diff < 2 * d.se, "a positive gain, inside 2 standard errors"
    rec = judge(c, p, KeepRule(keep_z=2.0), N, 1)
    assert not rec.kept and rec.decision == "parent kept" and rec.paired
    assert rec.diff == pytest.approx(d.diff) and rec.se == pytest.approx(d.se)


def test_a_clear_paired_gain_is_kept():
    child = list(PARENT)
    child[25:45] = [1.0] * 20                  # 20 collisions become successes, nothing lost
    rec = judge(_ind("c", child), _ind("p", PARENT), KeepRule(keep_z=2.0), N, 1)
    assert rec.kept and rec.diff == pytest.approx(0.8) and rec.diff > rec.margin
    # the training noise of the fidelity counts: with a large seed sd the same gain is not kept
    noisy = judge(_ind("c", child), _ind("p", PARENT), KeepRule(keep_z=2.0, seed_sd=0.5), N, 1)
    assert not noisy.kept and noisy.se > rec.se


def test_pairing_accepts_what_unpaired_errors_reject():
    """Six episodes the parent lost are won, nothing else changes: paired, the gain 0.24 is
    3 se; from the two candidates' own errors it is within 2 se."""
    child = list(PARENT)
    child[25:31] = [1.0] * 6
    c, p = _ind("c", child), _ind("p", PARENT)
    paired = judge(c, p, KeepRule(keep_z=2.0), N, 1)
    assert paired.kept and paired.paired
    c.extra.pop("scores"), p.extra.pop("scores")
    unpaired = judge(c, p, KeepRule(keep_z=2.0), N, 1)
    assert not unpaired.paired and unpaired.diff == pytest.approx(paired.diff)
    assert not unpaired.kept and unpaired.se > paired.se


def test_pairing_rejects_what_unpaired_errors_accept():
    """The child wins different scenarios than the parent: the same mean gain is noise when
    paired by scenario."""
    child = [-1.0] * 25 + [1.0] * 25
    child[:6] = [1.0] * 6
    c, p = _ind("c", child), _ind("p", PARENT)
    paired = judge(c, p, KeepRule(keep_z=1.0), N, 1)
    assert not paired.kept and paired.diff == pytest.approx(0.24)
    c.extra.pop("scores"), p.extra.pop("scores")
    assert judge(c, p, KeepRule(keep_z=1.0), N, 1).kept


def test_pairs_are_the_same_scenarios_and_training_seeds():
    a = EpisodeScores(H=5, scores={(0, 7): 1.0, (0, 8): -1.0, (1, 7): 1.0, (1, 9): 0.0})
    b = EpisodeScores(H=5, scores={(1, 7): -1.0, (0, 8): -1.0, (0, 7): 0.0, (2, 7): 1.0})
    d = paired_diff(a, b)
    assert d.n_pairs == 3 and d.n_seeds == 2 and d.diff == pytest.approx((1 + 0 + 2) / 3)
    with pytest.raises(ValueError, match="same scenarios"):
        paired_diff(a, EpisodeScores(H=5, scores={(0, 1): 1.0, (0, 2): 1.0}))


def test_read_scores_counts_the_full_length_outcome(tmp_path):
    ep = pd.DataFrame({"H": [5, 5, 5], "seed": [1, 2, 3], "train_seed": [0, 0, 0],
                       "outcome": ["timeout", "timeout", "success"],
                       "outcome_full": ["success", "collision", "success"]})
    ep.to_csv(tmp_path / "episodes.csv", index=False)
    sc = read_scores(tmp_path / "episodes.csv", 5)
    assert sc.scores == {(0, 1): 1.0, (0, 2): -1.0, (0, 3): 1.0}


def _write_episodes(folder, vals, train_seeds=(0,)):
    folder.mkdir(parents=True, exist_ok=True)
    rows = [{"H": 20, "seed": 200_000 + i, "train_seed": t, "outcome": OUT[float(v)]}
            for t in train_seeds for i, v in enumerate(vals)]
    pd.DataFrame(rows).to_csv(folder / "episodes.csv", index=False)


def test_refinement_keeps_only_real_gains(tmp_path):
    """Lineage 0's edit is a gain inside the noise: the lineage keeps its parent, refines it
    again and the edit is not ranked; lineage 1's edit is a clear paired gain: kept."""
    rng = np.random.default_rng(1)
    noisy = [float(x) for x in rng.choice([1.0, -1.0], N)]
    noisy[:5] = [1.0] * 5
    clear = list(PARENT)
    clear[25:45] = [1.0] * 20
    table = {"s2-r00-c00": PARENT, "s2-r01-c00": noisy, "s2-r00-c01": PARENT, "s2-r01-c01": clear}

    def evaluate(cfg, ind, runs, folder):
        vals = np.asarray(table.get(ind.id, [-1.0] * N), float)
        _write_episodes(folder, vals)
        return {"SR": float((vals == 1).mean()), "CR": float((vals == -1).mean()), "TR": 0.0,
                "NT": 20.0, "PL": 10.0, "ITR": 5.0, "SD": 0.4}, []

    init = [Individual(id=f"s1-c{k}", generation=0, source=f"# v{k}\n" + SEED_REWARD_SOURCE,
                       func_name="compute_reward", operation="initial") for k in range(2)]
    cfg = RefineConfig(stage="stage2", rounds=3, train_steps=100, eval_episodes=N)
    assert cfg.keep_rule == "paired_se" and cfg.keep_z == 2.0
    prop = ScriptedRefiner()
    s = RefineSearch(cfg, prop, init, tmp_path, train=FakeTrainer(), evaluate=evaluate)
    final, ranking = s.run()
    r1, r2 = s.rounds[1], s.rounds[2]
    assert r1[0].extra["keep"]["decision"] == "parent kept" and r1[1].extra["keep"]["kept"]
    assert r2[0].parents == ("s2-r00-c00",) and r2[0].extra["base"]["reverted"]
    assert r2[1].parents == ("s2-r01-c01",) and not r2[1].extra["base"]["reverted"]
    assert "not beyond the noise" in [fb for cid, fb in prop.calls if cid == "s2-r00-c00"][-1].history
    # the ranking holds each lineage's current version, not the rejected edit
    assert "s2-r01-c00" not in ranking.order and "s2-r01-c01" in ranking.order
    hist = s.history_table()
    row = hist[hist["id"] == "s2-r01-c00"].iloc[0]
    assert not row["kept"] and row["keep_against"] == "s2-r00-c00" and row["keep_paired"]
    assert 0 < row["keep_diff"] < row["keep_margin"] and row["keep_pairs"] == N
    assert row["next_base"] == "s2-r00-c00" and row["reverted"]
    assert set(hist.columns) >= {"q_se", "q_lo", "q_hi", "keep_se", "keep_reason"}
    # round.json records the decision (a resumed stage reads it back)
    saved = json.loads((tmp_path / "rounds" / "g01" / "round.json").read_text())
    assert saved["candidates"][0]["extra"]["keep"]["kept"] is False
    # the old rule on the same measurements ranks every version
    old = ranking_pool([s.lineage(k) for k in range(2)], s.all_versions(),
                       KeepRule(rule="revert_z"), N, 1)
    assert "s2-r01-c00" in [i.id for i in old]


def test_revert_rule_is_recorded_too():
    p, c = _ind("p", PARENT), _ind("c", [-1.0] * N)
    c.extra["base"] = {"id": "p"}
    cur, recs = walk([p, c], KeepRule(rule="revert_z"), N, 1)
    assert cur is p and recs[1].decision == "reverted" and recs[1].diff == pytest.approx(-1.0)


def test_the_handoff_carries_the_uncertainty(tmp_path):
    """Stage II's ranking rows and candidates carry q with its SE and interval and the paired gap
    to the next; Stage III's selection reads them and its initial versions record them."""
    a = _ind("a", [1.0] * 30 + [-1.0] * 20)
    b = _ind("b", [1.0] * 29 + [-1.0] * 21)
    c = _ind("c", [1.0] * 10 + [-1.0] * 40)
    rows = ranking_rows([a, b, c], ("SR", "CR"), N, 1, seed_sd=0.1)
    assert all(r["q_se"] > 0 and r["q_lo"] < r["q"] < r["q_hi"] for r in rows)
    assert rows[0]["vs_next"]["id"] == "b" and rows[0]["vs_next"]["paired"]
    assert rows[-1]["vs_next"] is None
    pop = {"ranking": rows, "candidates": [i.to_dict() for i in (a, b, c)]}
    (tmp_path / "population.json").write_text(json.dumps(pop))
    from evonav.stages._common import load_ranked_population

    loaded = load_ranked_population(tmp_path / "population.json", 1)
    sel = selection_report(pop["ranking"], loaded, 1, z=2.0)
    assert sel["rows"][0]["selected"] and not sel["rows"][1]["selected"]
    assert sel["rows"][0]["q_se"] == pytest.approx(rows[0]["q_se"])
    assert sel["cut"]["last"] == "a" and not sel["cut"]["beyond_noise"]
    assert "within the noise" in sel["note"]
    assert selection_report(pop["ranking"], loaded, 2)["cut"]["beyond_noise"]
    a2 = Individual.from_dict(pop["candidates"][0])
    a2.extra["score"] = {"q": rows[0]["q"], "q_se": rows[0]["q_se"]}
    s3 = RefineSearch(RefineConfig(stage="stage3", horizon_steps=None), ScriptedRefiner(), [a2],
                      tmp_path / "s3", train=FakeTrainer(), evaluate=lambda *x: ({}, []))
    assert s3.initial[0].extra["handoff"]["q_se"] == pytest.approx(rows[0]["q_se"])
    assert "scores" not in s3.initial[0].extra, "the previous stage's episodes are not this one's"


def test_fingerprint_names_the_rule():
    a, b = RefineConfig(), RefineConfig(keep_rule="revert_z")
    assert a.fingerprint()["keep_rule"] == "paired_se" and a.fingerprint() != b.fingerprint()
    assert a.eval_fingerprint() == b.eval_fingerprint(), "the rule does not change an evaluation"
    assert RefineConfig(outcome_horizon="short").eval_fingerprint() != a.eval_fingerprint()
    assert "outcome_horizon" not in RefineConfig(horizon_steps=None).fingerprint()
    with pytest.raises(ValueError, match="keep_rule"):
        RefineConfig(keep_rule="best")
    with pytest.raises(ValueError, match="outcome_horizon"):
        RefineConfig(outcome_horizon="long")


def test_stage_runners_hand_the_uncertainty_on(tmp_path, monkeypatch):
    """Stage II then Stage III through the stage runner (training and evaluation scripted):
    Stage II's population.json ranks with q +- se; Stage III's metrics.json reports what it took
    with Stage II's intervals; the keep rule is in the fingerprint and the records."""
    import evonav.search.refine as refine
    from evonav.params import load_preset
    from evonav.search.stage2 import config_from_params as c2
    from evonav.search.stage3 import config_from_params as c3
    from evonav.stages._refine import run_refine_stage

    def evaluate(cfg, ind, runs, folder):
        rng = np.random.default_rng(int(ind.digest, 16) % 2**32)
        vals = rng.choice([1.0, -1.0], cfg.eval_episodes, p=[p := rng.uniform(0.2, 0.8), 1 - p])
        folder.mkdir(parents=True, exist_ok=True)
        pd.DataFrame([{"H": cfg.human_nums[0], "seed": 1000 + i, "train_seed": 0,
                       "outcome": OUT[float(v)]} for i, v in enumerate(vals)]
                     ).to_csv(folder / "episodes.csv", index=False)
        return {"SR": float((vals > 0).mean()), "CR": float((vals < 0).mean()), "TR": 0.0,
                "NT": 20.0, "PL": 10.0, "ITR": 5.0, "SD": 0.4}, []

    monkeypatch.setattr(refine, "default_train", FakeTrainer())
    monkeypatch.setattr(refine, "default_evaluate", evaluate)
    p = load_preset("smoke")
    p["stage2"]["eval_episodes"] = p["stage3"]["eval_episodes"] = N
    cands = [Individual(id=f"s1-c{k}", generation=0, func_name="compute_reward",
                        source=SEED_REWARD_SOURCE.replace("10.0", f"{10 + k}.5"),
                        operation="initial", score=1 - 0.01 * k) for k in range(3)]
    s1 = tmp_path / "s1.json"
    s1.write_text(json.dumps({"ranking": [{"rank": k + 1, "id": c.id, "score": c.score}
                                          for k, c in enumerate(cands)],
                              "candidates": [c.to_dict() for c in cands]}))
    m2 = run_refine_stage(p, tmp_path / "s2", stage="stage2", config=c2(p), input_path=s1,
                          population=3)
    assert m2["selection"] is None, "Stage I ranks by Score1: no q to carry"
    assert m2["keep_rule"]["keep_rule"] == "paired_se" and m2["best_q_se"] > 0
    assert m2["kept_edits"] + m2["rejected_edits"] == 3
    pop2 = json.loads((tmp_path / "s2" / "population.json").read_text())
    assert all(r["q_lo"] <= r["q"] <= r["q_hi"] for r in pop2["ranking"])
    assert all(c["extra"]["score"]["q_se"] > 0 for c in pop2["candidates"])
    m3 = run_refine_stage(p, tmp_path / "s3", stage="stage3", config=c3(p),
                          input_path=tmp_path / "s2" / "population.json", population=2)
    sel = m3["selection"]
    assert [r["id"] for r in sel["rows"] if r["selected"]] == [r["id"] for r in pop2["ranking"][:2]]
    assert sel["rows"][0]["q_se"] == pytest.approx(pop2["ranking"][0]["q_se"])
    assert sel["cut"]["first_out"] == pop2["ranking"][2]["id"] and "noise" in sel["note"]
    hist3 = pd.read_csv(tmp_path / "s3" / "history.csv")
    assert set(hist3["keep_rule"]) == {"paired_se"}
    # the resolved rule is in the stage fingerprint: a params file without the keep keys
    # fingerprints as the defaults it runs with, another rule differs
    fp = (tmp_path / "s2" / "fingerprint.txt").read_text()
    from evonav.stages._common import fingerprint

    bare = {k: v for k, v in p["stage2"].items()
            if k not in ("keep_rule", "keep_z", "keep_seed_sd", "revert_z", "outcome_horizon")}
    assert c2({**p, "stage2": bare}).keep_seed_sd == 0.0
    bare["keep_seed_sd"] = p["stage2"]["keep_seed_sd"]
    for group, same in ((bare, True), ({**p["stage2"], "keep_rule": "revert_z"}, False)):
        q = {**p, "stage2": group}
        cfg = c2(q)
        got = fingerprint({**q, "stage2": {**q["stage2"], **cfg.rule_params()}},
                          ("stage2", "llm", "seed", "sim", "eval"), [s1])
        assert (got == fp.strip()) is same
