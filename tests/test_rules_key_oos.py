"""Issue 27 item 2: the rules key is chosen out of sample. The choice reads the selection half's
outcomes only; the preference rule picks a tied key that keeps the seed off the ceiling and does
not penalise a safety term; the truth is read from the fidelity sweep's outcome store."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import key_choice as kc  # noqa: E402
import evonav.search.reward_set as rset  # noqa: E402

NR = 500  # bootstrap resamples: enough for the intervals these scripted numbers need


def _swap(order: list[str], pairs) -> list[str]:
    o = list(order)
    for a, b in pairs:
        o[a], o[b] = o[b], o[a]
    return o


def scripted(split):
    """Score1 of three keys and a truth q over the 32 rewards. On the selection half, A ranks
    like the truth but for 3 adjacent swaps, B for 4 (tied with A), C in reverse. A penalises
    the safety term (seed+safety_exp below the seed), B and C do not."""
    sel = [n for n in split["selection"] if n != "seed"]
    sel = sel[:7] + ["seed"] + sel[7:]  # the seed in the middle: off the ceiling
    held = list(split["heldout"])
    q = pd.Series({n: 0.05 * i for i, n in enumerate(sel)}
                  | {n: float(v) for n, v in zip(held, np.linspace(-0.4, 0.8, len(held)))})
    rng = np.random.default_rng(3)
    score = pd.DataFrame(index=sel + held, columns=["A", "B", "C"], dtype=float)
    for key, order in (("A", _swap(sel, [(0, 1), (4, 5), (9, 10)])),
                       ("B", _swap(sel, [(0, 1), (4, 5), (9, 10), (12, 13)])),
                       ("C", sel[::-1])):
        score.loc[order, key] = np.linspace(0.1, 0.9, len(order))
        score.loc[held, key] = rng.uniform(0.0, 0.8, len(held))
    for key in ("A", "B", "C"):
        s = score.loc["seed", key]
        score.loc["seed+safety_exp", key] = s - 0.01 if key == "A" else s + 0.01
        score.loc["full_safe", key] = score.loc["full_unsafe", key] + 0.01
    return score, q


def test_preference_rule_picks_the_safe_tied_key():
    split = rset.split_halves()
    score, q = scripted(split)
    table, choice = kc.oos_table(score, q, split, ["A", "B", "C"], n_resamples=NR)
    assert choice.best == "A" and "B" in choice.tied and "C" not in choice.tied
    assert choice.key == "B", choice.reason
    t = table.set_index("key")
    assert not t.loc["A", "safety not penalised"] and t.loc["B", "safety not penalised"]
    assert t.loc["B", "seed off ceiling"] and t.loc["B", "headroom"] > 0
    assert t.loc["B", "chosen"] and t.loc["B", "n_sel"] == 16 and t.loc["B", "n_held"] == 16
    # without B's safety property no tied key has both: the best is chosen and the reason says so
    score.loc["seed+safety_exp", "B"] = score.loc["seed", "B"] - 0.5
    _, c2 = kc.oos_table(score, q, split, ["A", "B", "C"], n_resamples=NR)
    assert c2.key == "A" and "none of" in c2.reason and "safety_not_penalised" in c2.reason


def test_choice_uses_only_the_selection_half():
    split = rset.split_halves()
    score, q = scripted(split)
    _, base = kc.oos_table(score, q, split, ["A", "B", "C"], n_resamples=NR)
    held = list(split["heldout"])
    for q_held in (-q[held], pd.Series(np.random.default_rng(9).uniform(-1, 1, len(held)), index=held),
                   q[held] * 0 + 0.3):
        q2 = q.copy()
        q2[held] = q_held.to_numpy()
        t2, c2 = kc.oos_table(score, q2, split, ["A", "B", "C"], n_resamples=NR)
        assert (c2.key, c2.best, c2.tied, c2.reason) == (base.key, base.best, base.tied, base.reason)
        assert c2.selection == base.selection
    # held-out outcomes do reach the report, and selection outcomes do move the choice
    t1, _ = kc.oos_table(score, q, split, ["A", "B", "C"], n_resamples=NR)
    q3 = q.copy()
    q3[held] = -q[held].to_numpy()
    t3, _ = kc.oos_table(score, q3, split, ["A", "B", "C"], n_resamples=NR)
    assert t3["held-out rho"].tolist() == pytest.approx((-t1["held-out rho"]).tolist())
    q4 = q.copy()
    sel = list(split["selection"])
    q4[sel] = -q[sel].to_numpy()
    _, c4 = kc.oos_table(score, q4, split, ["A", "B", "C"], n_resamples=NR)
    assert c4.best == "C"


def test_truth_q_reads_the_sweep_store(tmp_path):
    import argparse

    import fidelity_sweep as fs
    import rules_key

    from evonav.search.outcome_store import OutcomeStore, recipe_key
    from evonav.search.population import source_digest

    params = fs.load_params(argparse.Namespace(preset="laptop", setting="random"))
    key = recipe_key(fs.truth_cfg(params))
    store = OutcomeStore(tmp_path)
    ext = rset.extended_set()
    for name, seeds in (("seed", (0, 1)), ("sparse", (0,)), ("crowdnav", (0, 1, 2))):
        for s in seeds:
            store.put({"reward": "any label", "digest": source_digest(ext[name]), "recipe": key,
                       "seed": s, "ok": True, "q": 0.1 * s + (0.5 if name == "seed" else 0.0)})
    store.put({"reward": "seed", "digest": source_digest(ext["seed"]), "recipe": "otherrecipe",
               "seed": 0, "ok": True, "q": -1.0})
    q = rules_key.truth_q(tmp_path, "laptop", "random", [0, 1])
    assert set(q.index) == {"seed", "crowdnav"}, "a reward missing a truth seed is left out"
    assert q["seed"] == pytest.approx(0.55) and q["crowdnav"] == pytest.approx(0.05)


def test_rho_ci_matches_the_proxy_consistency_statistic():
    from evonav.report.proxy import bootstrap_spearman, spearman

    rng = np.random.default_rng(1)
    for n in (3, 7, 16):
        x = rng.normal(size=n)
        y = x + rng.normal(size=n)
        x[-1] = x[-2]  # a tie
        lo, hi, _ = bootstrap_spearman(x, y, 300, 4)
        assert kc.rho_ci(x, y, n_resamples=300, seed=4) == pytest.approx((spearman(x, y), lo, hi))
    assert np.isnan(kc.rho_ci([1, 1, 1], [1, 2, 3])[0])
