"""Issue 27 item 1: the reward sets and their fixed split, the fidelity choice rule, the outcome
store (resume, sharing by digest + recipe) and the sweep table, with scripted trainings."""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import fidelity_sweep as fs  # noqa: E402
import evonav.search.reward_set as rset  # noqa: E402

from evonav.search.fidelity_choice import FidelityScore, choose_fidelity, qualifies  # noqa: E402
from evonav.search.outcome_store import (OutcomeStore, measure_per_seed, recipe_key,  # noqa: E402
                                         train_key)
from evonav.search.population import source_digest  # noqa: E402
from evonav.search.refine_config import RefineConfig  # noqa: E402

#: The selection half as drawn when the split was fixed (before any score was computed).
SELECTION = ["collision_blind", "expert_r1", "expert_r3", "expert_v3", "full_unsafe", "neutral_r1",
             "neutral_r2", "neutral_v2", "neutral_v4", "random_expert_1", "random_expert_2",
             "random_neutral_1", "random_neutral_2", "seed", "seek_humans", "sparse"]


# ------------------------------------------------------------------------------ reward sets
def test_sets_and_old_api():
    old = rset.reward_set()
    ext = rset.extended_set()
    assert len(old) == 16 and list(ext)[:16] == list(old)
    assert all(ext[n] == old[n] for n in old), "reward_set() callers get what they got before"
    assert len(ext) >= 32
    assert len({source_digest(s) for s in ext.values()}) == len(ext), "no duplicate code"
    for lib in ("expert", "neutral"):
        assert sum(n.startswith((f"{lib}_", f"random_{lib}_")) for n in ext) >= 5
    fset = rset.fidelity_set()
    assert len(fset) >= 16 and set(fset) <= set(ext)
    assert {rset.origin(n) for n in fset} == {"hand", "generated"}
    # proxy_consistency's fixed sets, by name, with the sizes the plan counts
    assert {w: len(rset.named_set(w)) for w in rset.FIXED_SETS} == rset.FIXED_SETS
    assert rset.named_set("fidelity_set") == fset


def test_split_is_fixed_disjoint_and_stratified():
    h = rset.split_halves()
    sel, held = set(h["selection"]), set(h["heldout"])
    assert not sel & held and sel | held == set(rset.extended_set())
    assert abs(len(sel) - len(held)) <= 1
    assert sorted(sel) == SELECTION, "the split must not change once outcomes are known"
    for half in (sel, held):
        assert {rset.origin(n) for n in half} == {"hand", "generated"}
        assert 6 <= len(half & set(rset.FIDELITY_SET)) <= 10
    # names alone decide it: another order of the same names gives the same halves
    names = list(rset.extended_set())[::-1]
    h2 = rset.split_halves(names)
    assert set(h2["selection"]) == sel and set(h2["heldout"]) == held
    assert set(rset.split_halves(salt="other")["selection"]) != sel


def test_reward_selection_shards_and_order():
    ns = lambda **kw: argparse.Namespace(**{"set": "all", "only": None, "shard": None, **kw})  # noqa: E731
    every = list(fs._rewards(ns()))
    assert every[:16] == list(rset.FIDELITY_SET) and len(every) == len(rset.extended_set())
    a, b = list(fs._rewards(ns(shard="0/2"))), list(fs._rewards(ns(shard="1/2")))
    assert not set(a) & set(b) and sorted(a + b) == sorted(every)
    assert list(fs._rewards(ns(set="fidelity", only=["sparse", "seed"]))) == ["seed", "sparse"]
    with pytest.raises(SystemExit):
        fs._rewards(ns(only=["no_such_reward"]))


# ------------------------------------------------------------------------------ choice rule
def test_choice_picks_cheapest_qualifying():
    scores = [FidelityScore("cheap_noisy", 10, 0.75, -0.05, 0.95),  # lower bound not > 0
              FidelityScore("cheap_weak", 12, 0.55, 0.10, 0.80),      # rho below 0.6
              FidelityScore("mid", 40, 0.62, 0.05, 0.85),             # qualifies, cheapest
              FidelityScore("dear", 200, 0.90, 0.70, 0.97),           # qualifies, better, dearer
              FidelityScore("undefined", 1, float("nan"), float("nan"), float("nan"))]
    c = choose_fidelity(scores)
    assert c.qualifies and c.name == "mid" and c.qualifying == ("mid", "dear")
    assert not qualifies(scores[0]) and not qualifies(scores[1]) and qualifies(scores[3])
    assert choose_fidelity(scores[:1] + scores[3:]).name == "dear"
    # an unfinished fidelity (fewer rewards) is not eligible, however cheap
    partial = [FidelityScore("partial", 5, 0.95, 0.5, 0.99, n=6),
               FidelityScore("full", 40, 0.7, 0.2, 0.9, n=16)]
    c = choose_fidelity(partial, min_n=16)
    assert c.name == "full" and "1 with fewer than 16 rewards" in c.reason
    assert choose_fidelity(partial).name == "partial"


def test_choice_reports_none_qualifies():
    scores = [FidelityScore("a", 10, 0.40, -0.20, 0.80), FidelityScore("b", 50, 0.58, 0.05, 0.85),
              FidelityScore("c", 5, 0.58, -0.30, 0.90)]
    c = choose_fidelity(scores)
    assert not c.qualifies and c.qualifying == ()
    assert c.name == "b", "the best found: highest rho, then the higher lower bound"
    assert c.reason.startswith("none qualifies")
    assert choose_fidelity([]).name is None


# ------------------------------------------------------------------------------ outcome store
@dataclass
class FakeRun:
    seed: int
    ok: bool = True
    env_steps: int = 100
    wall_s: float = 2.0
    cpu_s: float = 3.0
    model_path: str | None = "m.zip"
    failure: dict | None = None
    curve: list = field(default_factory=list)


def _q_of(source: str, seed: int) -> float:
    return (int(hashlib.sha256(source.encode()).hexdigest()[:6], 16) % 90 + 5 * seed) / 100


class Trainer:
    """Records what it is asked to train; a source with FAIL / INFRA fails."""

    def __init__(self, kill_on: str | None = None):
        self.calls: list[tuple[str, tuple[int, ...]]] = []
        self.kill_on = kill_on

    def __call__(self, cfg, pop, round_dir, ckpt):
        ind = pop[0]
        if self.kill_on and self.kill_on in ind.source:
            raise KeyboardInterrupt("killed")
        self.calls.append((ind.id, tuple(cfg.train_seeds)))
        if "FAIL" in ind.source:
            runs = [FakeRun(s, ok=False, model_path=None,
                            failure={"kind": "exception", "message": "boom"}) for s in cfg.train_seeds]
        elif "INFRA" in ind.source:
            runs = [FakeRun(s, ok=False, model_path=None,
                            failure={"kind": "crash", "message": "worker died"}) for s in cfg.train_seeds]
        else:
            runs = [FakeRun(s) for s in cfg.train_seeds]
        return {ind.id: runs}


def evaluate(cfg, ind, runs, folder):
    """Writes an episodes table whose per-seed SR is _q_of(source, seed) (no collisions)."""
    rows = []
    n = 100
    for r in runs:
        k = int(round(_q_of(ind.source, r.seed) * n))
        for e in range(n):
            succ = e < k
            rows.append({"seed": e, "setting": "random", "policy": ind.id, "H": cfg.human_nums[0],
                         "outcome": "success" if succ else "timeout", "success": succ,
                         "collision": False, "timeout": not succ, "steps": 100, "time_s": 25.0,
                         "nav_time_s": 20.0 if succ else np.nan, "path_length_m": 10.0,
                         "intrusion_steps": 0, "itr_pct": 0.0, "intrusion_dist_sum_m": 0.0,
                         "intrusion_dist_sqsum_m2": 0.0, "intrusion_dist_mean_m": np.nan,
                         "min_dist_m": 1.0, "min_gap_m": 0.5, "return": 1.0, "time_limit_s": 50.0,
                         "train_seed": r.seed})
    folder.mkdir(parents=True, exist_ok=True)
    pd.DataFrame(rows).to_csv(folder / "episodes.csv", index=False)
    return {}, []


CFG = RefineConfig(stage="stage2", rounds=1, train_steps=1000, train_seeds=(0, 1), eval_episodes=100,
                   human_nums=(5,))
REWARDS = {"a": "# a\n", "b": "# b KILL\n", "c": "# c FAIL\n", "d": "# d INFRA\n"}


def test_resume_skips_finished_trainings(tmp_path):
    store = OutcomeStore(tmp_path / "out")
    t1 = Trainer(kill_on="KILL")
    with pytest.raises(KeyboardInterrupt):  # killed while training b: a is kept
        measure_per_seed(CFG, REWARDS, store, tmp_path / "runs", train=t1, evaluate=evaluate)
    assert t1.calls == [("a", (0, 1))]
    assert len(store.rows()) == 2
    t2 = Trainer()
    new = measure_per_seed(CFG, REWARDS, store, tmp_path / "runs", train=t2, evaluate=evaluate)
    assert [c[0] for c in t2.calls] == ["b", "c", "d"], "a is not trained again"
    rows = store.rows()
    assert len(new) == 4 and len(rows) == 6, "b and c stored, d (machinery failure) not"
    c = rows[rows["reward"] == "c"]
    assert (~c["ok"].astype(bool)).all() and (c["q"] == -1.0).all()
    a = store.lookup(source_digest("# a\n"), recipe_key(CFG))
    assert list(a["seed"]) == [0, 1] and a["q"].tolist() == [_q_of("# a\n", 0), _q_of("# a\n", 1)]
    assert (a["train_cpu_s"] == 3.0).all()
    # a third seed: only it is trained, only the infra-failed d is retried in full
    t3 = Trainer()
    measure_per_seed(dataclasses.replace(CFG, train_seeds=(0, 1, 2)), REWARDS, store,
                     tmp_path / "runs", train=t3, evaluate=evaluate)
    assert t3.calls == [("a", (2,)), ("b", (2,)), ("c", (2,)), ("d", (0, 1, 2))]


def test_recipe_keys_share_what_they_should():

    more_seeds = dataclasses.replace(CFG, train_seeds=(0, 1, 2), workers=7)
    assert recipe_key(more_seeds) == recipe_key(CFG), "seeds and workers are not in the recipe"
    e50 = dataclasses.replace(CFG, eval_episodes=50)
    assert recipe_key(e50) != recipe_key(CFG) and train_key(e50) == train_key(CFG)
    assert train_key(dataclasses.replace(CFG, train_steps=2000)) != train_key(CFG)
    assert recipe_key(dataclasses.replace(CFG, outcome_horizon="short")) != recipe_key(CFG)


def test_truth_is_the_proxy_consistency_stage3_recipe():
    """The sweep's ground truth and proxy consistency's Stage III fidelity (laptop) have one
    recipe key, so their per-seed rows are interchangeable where the code coincides."""
    from evonav.stages import proxy_consistency as pc
    from evonav.stages._common import with_setting

    args = argparse.Namespace(preset="laptop", setting="random")
    params = fs.load_params(args)
    truth = fs.truth_cfg(params)
    assert truth.train_steps == params["stage3"]["train_steps"] and truth.human_nums == (20,)
    assert truth.horizon_steps is None and truth.crowd is not None and truth.train_seeds == (0, 1)
    _, cfg3 = pc._configs(with_setting(params, "random"))
    assert recipe_key(cfg3) == recipe_key(truth)
    # every fidelity has its own recipe or shares one only with its seed variants; a scaled
    # (proof) run keeps them apart and away from the real ones
    for scale in (1.0, 0.01):
        keys = {n: recipe_key(fs.fidelity_cfg(params, f, scale=scale, episode_scale=0.1))
                for n, f in fs.FIDELITIES.items()}
        keys["truth"] = recipe_key(fs.truth_cfg(params, scale=scale, episode_scale=0.1))
        groups = {}
        for n, k in keys.items():
            groups.setdefault(k, []).append(n)
        # seed variants (name with _x2 / _x3) share their base's recipe, nothing else does
        want: dict[str, list[str]] = {}
        for n in keys:
            want.setdefault(n.replace("_x2", "").replace("_x3", ""), []).append(n)
        assert sorted(map(sorted, groups.values())) == sorted(map(sorted, want.values()))
        assert ["a2c_40k", "a2c_40k_x2", "a2c_40k_x3"] in map(sorted, groups.values())
    assert recipe_key(fs.truth_cfg(params, scale=0.01)) != recipe_key(truth)


def test_sweep_table_scores_and_chooses(tmp_path):
    """Scripted rows: a2c_40k orders the rewards like the truth, ppo_100k in reverse."""
    args = argparse.Namespace(preset="laptop", setting="random")
    params = fs.load_params(args)
    store = OutcomeStore(tmp_path)
    ext = rset.extended_set()
    names = list(rset.FIDELITY_SET)[:8]
    cfgs = {"truth": fs.truth_cfg(params), "a2c_40k": fs.fidelity_cfg(params, fs.FIDELITIES["a2c_40k"]),
            "ppo_100k": fs.fidelity_cfg(params, fs.FIDELITIES["ppo_100k"])}
    for k, n in enumerate(names):
        for fid, cfg in cfgs.items():
            q = {"truth": k / 10, "a2c_40k": k / 20, "ppo_100k": -k / 10}[fid]
            for s in cfg.train_seeds:
                store.put({"reward": n, "digest": source_digest(ext[n]), "recipe": recipe_key(cfg),
                           "seed": s, "ok": True, "SR": q, "CR": 0.0, "q": q + 0.001 * s,
                           "train_cpu_s": 100.0 if fid == "ppo_100k" else 20.0, "eval_cpu_s": 1.0})
    table, choice, info = fs.sweep_table(store, params, names, n_resamples=200)
    t = table.set_index("fidelity")
    assert t.loc["a2c_40k", "n"] == 8 and t.loc["a2c_40k", "rho"] == pytest.approx(1.0)
    assert t.loc["ppo_100k", "rho"] == pytest.approx(-1.0)
    assert t.loc["a2c_40k", "CPU-s per reward"] == pytest.approx(21.0)
    assert t.loc["a2c_40k_x2", "n"] == 0, "a fidelity lacking seed 1 is not scored"
    assert choice.qualifies and choice.name == "a2c_40k"
    assert info["truth_rewards"] == 8 and info["truth_seed_rho"][0] == pytest.approx(1.0)


def test_table_per_setting_goes_to_its_own_folder(tmp_path):
    """w/o random reads only its own recipes and writes beside, not over, the w/ random table."""
    ext = rset.extended_set()
    names = list(rset.FIDELITY_SET)
    store = OutcomeStore(tmp_path / "outcomes")
    for setting, sign in (("random", 1), ("no_random", -1)):
        params = fs.load_params(argparse.Namespace(preset="laptop", setting=setting))
        for fid, cfg in (("truth", fs.truth_cfg(params)),
                         ("a2c_40k", fs.fidelity_cfg(params, fs.FIDELITIES["a2c_40k"]))):
            for k, n in enumerate(names):
                q = k / 20 if fid == "truth" else sign * k / 20
                for s in cfg.train_seeds:
                    store.put({"reward": n, "digest": source_digest(ext[n]), "recipe": recipe_key(cfg),
                               "seed": s, "ok": True, "SR": q, "CR": 0.0, "q": q + 0.001 * s,
                               "train_cpu_s": 20.0, "eval_cpu_s": 1.0})
    for setting in ("random", "no_random"):
        fs.cmd_table(argparse.Namespace(preset="laptop", setting=setting, out=str(tmp_path), md=None,
                                        scale=1.0, episode_scale=1.0, truth_seeds=[0, 1],
                                        bootstrap=50, seed=0))
    assert fs.table_dir(tmp_path, "random") == tmp_path
    for folder, rho in ((tmp_path, 1.0), (tmp_path / "no_random", -1.0)):
        t = pd.read_csv(folder / "table.csv").set_index("fidelity")
        assert t.loc["a2c_40k", "n"] == len(names)
        assert t.loc["a2c_40k", "rho"] == pytest.approx(rho), folder
        assert (folder / "meta.json").exists() and (folder / "table.md").exists()
    assert "Setting: `no_random`" in (tmp_path / "no_random" / "table.md").read_text()
    assert "Setting: `random`" in (tmp_path / "table.md").read_text()
    # 2 settings x (2 truth seeds + 1 a2c_40k seed) per reward
    assert len(pd.read_csv(tmp_path / "outcomes.csv")) == 2 * 3 * len(names), "both settings"


@pytest.mark.slow
def test_tiny_real_training_through_the_project_path(tmp_path):
    """One real tiny A2C training and evaluation through default_train / default_evaluate."""
    args = argparse.Namespace(preset="laptop", setting="random")
    cfg = fs.fidelity_cfg(fs.load_params(args), fs.FIDELITIES["a2c_40k"], workers=1, scale=0.0125,
                          episode_scale=0.04)
    store = OutcomeStore(tmp_path / "out")
    rows = measure_per_seed(cfg, {"seed": rset.extended_set()["seed"]}, store, tmp_path / "runs")
    assert len(rows) == 1 and rows[0]["ok"] and rows[0]["episodes"] == 2
    assert rows[0]["train_cpu_s"] > 0 and rows[0]["env_steps"] >= 500
    assert measure_per_seed(cfg, {"seed": rset.extended_set()["seed"]}, store, tmp_path / "runs") == []


def test_seed_noise_pools_the_spread_across_seeds():
    """Two rewards x two seeds: sample variances 0.02 and 0.0 pool to 0.01; the independent-
    episode scale is (SR + CR - q^2) / E; a reward lacking a seed, one seed, or one complete
    reward give what they should."""
    rows = pd.DataFrame([
        {"digest": "a", "seed": 0, "q": 0.5, "SR": 0.7, "CR": 0.2, "episodes": 100},
        {"digest": "a", "seed": 1, "q": 0.3, "SR": 0.6, "CR": 0.3, "episodes": 100},
        {"digest": "b", "seed": 0, "q": 0.1, "SR": 0.4, "CR": 0.3, "episodes": 100},
        {"digest": "b", "seed": 1, "q": 0.1, "SR": 0.4, "CR": 0.3, "episodes": 100},
        {"digest": "c", "seed": 0, "q": 0.9, "SR": 0.9, "CR": 0.0, "episodes": 100},
    ])
    n = fs.seed_noise(rows, (0, 1))
    var_e = np.mean([(0.9 - 0.25) / 100, (0.9 - 0.09) / 100, (0.7 - 0.01) / 100, (0.7 - 0.01) / 100])
    assert n["n"] == 2, "a reward lacking a seed is left out"
    assert n["sd"] == pytest.approx(np.sqrt(0.01))
    assert n["sd_eval"] == pytest.approx(np.sqrt(var_e))
    same = rows.assign(q=lambda d: d["digest"].map({"a": 0.4, "b": 0.1, "c": 0.9}))
    assert fs.seed_noise(same, (0, 1))["sd"] == 0.0
    assert fs.seed_noise(rows, (0,)) is None and fs.seed_noise(rows[rows.digest != "b"], (0, 1)) is None


def test_rho_diff_is_paired_and_signed():
    """A fidelity that orders like the truth against one that reverses it: +2, an interval
    above 0; a fidelity against itself: 0 on every resample."""
    truth = np.arange(10.0)
    good, bad = truth * 2, -truth
    d, lo, hi = fs.rho_diff_ci(good, bad, truth, n_resamples=300)
    assert d == pytest.approx(2.0) and lo > 0
    rng = np.random.default_rng(1)
    noisy = truth + rng.normal(0, 3, 10)
    assert fs.rho_diff_ci(noisy, noisy, truth, n_resamples=300) == (0.0, 0.0, 0.0)
    assert all(np.isnan(fs.rho_diff_ci(truth[:2], truth[:2], truth[:2])))


def test_committed_rows_stay_addressable_under_todays_preset():
    """The recipe keys of the committed outcome rows (benchmarks/results/fidelity_sweep/outcomes)
    follow from today's laptop preset: the A2C fidelities keep the A2C proxy although Stage II's
    default is now the Stage III recipe at 500k, and Stage II's new default *is* ppo_500k's
    training (same train key; evaluated on its own manifest)."""
    from evonav.search.stage2 import config_from_params
    from evonav.stages._common import with_setting

    params = fs.load_params(argparse.Namespace(preset="laptop", setting="random"))
    got = {n: recipe_key(fs.fidelity_cfg(params, fs.FIDELITIES[n]))
           for n in ("a2c_40k", "a2c_40k_h20", "ppo_500k", "ppo_250k_h5")}
    assert got == {"a2c_40k": "54c444d8769d", "a2c_40k_h20": "ecfbc03fa13d",
                   "ppo_500k": "097091ea9e22", "ppo_250k_h5": "93774331a754"}
    assert recipe_key(fs.truth_cfg(params)) == "1710b1b70b18"
    store = fs.RESULTS / "outcomes"
    for key in (*got.values(), "1710b1b70b18"):
        assert (store / key / "recipe.json").is_file(), key
    s2 = config_from_params(with_setting(params, "random"))
    assert train_key(s2) == train_key(fs.fidelity_cfg(params, fs.FIDELITIES["ppo_500k"]))


def test_m2_rows_are_the_same_trainings_on_unshared_episodes():
    """An ``_m2`` fidelity trains exactly what its base trains and is evaluated on the stage2
    manifest, which the truth (stage3 manifest) does not share; only such rows compete."""
    params = fs.load_params(argparse.Namespace(preset="laptop", setting="random"))
    truth = fs.truth_cfg(params)
    for name, spec in fs.FIDELITIES.items():
        cfg = fs.fidelity_cfg(params, spec)
        if name.endswith("_m2"):
            base = fs.fidelity_cfg(params, fs.FIDELITIES[name[:-3]])
            assert cfg.stage == "stage2" and base.stage == "stage3" == truth.stage
            assert train_key(cfg) == train_key(base) and recipe_key(cfg) != recipe_key(base)
        elif spec["base"] == "stage2":
            assert cfg.stage != truth.stage  # the A2C rows never shared the truth's episodes
