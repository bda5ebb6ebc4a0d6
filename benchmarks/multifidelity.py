"""Multi-fidelity scheduling (ASHA) against EvoNav's three fixed stages, at equal compute, replayed.

    .venv/bin/python benchmarks/multifidelity.py [--setting random|no_random] [--pool 12] [--pools 300]

Issue 27, item 4. No training happens here: every number is a recorded training of the 16 rewards
of the fidelity set. w/ random: the fidelity sweep's rows
(``benchmarks/results/fidelity_sweep/outcomes.csv``, every fidelity below); w/o random: proxy
consistency's measurements of that setting
(``docs/results/proxy_consistency_fidelity_set/no_random_*.csv``: ``ppo_500k`` and ``truth``
only, so only the ladders without ``a2c_40k``). Each reward's Stage I Score1 under the default
key K1 comes from proxy consistency's measurements of the setting. A method sees a pool of rewards in
Stage I order (Score1, highest first), spends training env-steps at the fidelities below, and
deploys one reward. All methods select with the truth recipe's training seed ``s`` and are
judged by the other seed's outcome (the winner's curse stays out of the judgement); both
``s = 0`` and ``s = 1`` are run and averaged.

Fidelities (the recorded rows; env-steps per measurement as recorded):

- ``a2c_40k``: the old Stage II proxy (A2C, 40k env-steps, H = 5, E = 50), seed 0;
- ``ppo_500k``: Stage II's default since issue 27 (Stage III recipe at 500k, H = 20, E = 50,
  stage2 manifest), seed 0;
- ``truth``: the Stage III recipe at 2M (H = 20, E = 100, stage3 manifest), seed ``s``.

Methods:

- ``fixed3``: Score1 ranks the pool; the top ``--n2`` (8) are measured at ``ppo_500k``; its top
  ``--n3`` (2) at ``truth``; the best there is deployed. Its cost is the budget of every other
  method (equal compute);
- ``asha-<ladder>-eta<k>``: :func:`evonav.search.schedule.run_asha` (Optuna's successive-halving
  pruner) over the pool in Score1 order, capped at that budget;
- references, not competitors: ``score1_top`` (Stage I's first, one truth training),
  ``mean_pool`` (the expected outcome of a random pick) and ``oracle`` (the pool's best by the
  judging seed).

Pools: the full set, and ``--pools`` (300) subsets of ``--pool`` (12) of its rewards, drawn with
seed ``--seed`` from the C(16, 12) = 1820 (Optuna's bookkeeping costs about 0.1 s per run). The
subsets overlap, so their spread describes how the comparison depends on the pool; it is not
an interval over independent samples: with one set of 16 rewards the table is a description,
not a test.

Differences from the real pipeline, stated: no refinement (the candidates are fixed), Stage III
trains each finalist with one seed here (the judging seed must stay unseen), and ASHA measures
candidates one after another.
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from evonav.search.schedule import Rung, ScheduleConfig, run_asha  # noqa: E402

OUTCOMES = ROOT / "benchmarks/results/fidelity_sweep/outcomes.csv"
PC = ROOT / "docs/results/proxy_consistency_fidelity_set"
#: w/ random: fidelity -> (recipe key in the sweep's outcomes, seed or None = the selecting seed)
FIDELITIES = {"a2c_40k": ("54c444d8769d", 0), "ppo_500k": ("251efb9daf96", 0),
              "truth": ("1710b1b70b18", None)}
LADDERS = {"a2c>500k>truth": ("a2c_40k", "ppo_500k", "truth"),
           "500k>truth": ("ppo_500k", "truth"),
           "a2c>truth": ("a2c_40k", "truth")}
ETAS = (2, 3)


def _score1(setting: str) -> pd.Series:
    """Score1 (K1) per reward digest, from proxy consistency's measurements of the setting."""
    m = pd.read_csv(PC / f"{setting}_measurements.csv")
    return m.drop_duplicates("digest").set_index("digest")["score1"].astype(float)


def load(setting: str = "random") -> tuple[pd.DataFrame, pd.Series, list[str]]:
    """(q, env_steps) per (reward, fidelity, seed); Score1 (K1) per reward; the sources read.

    ``random``: the fidelity sweep's recorded rows (every fidelity above). ``no_random``: proxy
    consistency's measurements of that setting, which hold ``ppo_500k`` (its Stage II) and
    ``truth`` (its Stage III) per seed, with the env-steps of its costs file.
    """
    if setting == "random":
        o = pd.read_csv(OUTCOMES)
        o = o[o["ok"].astype(bool)].drop_duplicates(["reward", "recipe", "seed"])
        by_recipe = {rec: f for f, (rec, _) in FIDELITIES.items()}
        o = o[o["recipe"].isin(by_recipe)].assign(fidelity=lambda d: d["recipe"].map(by_recipe))
        seed_of = {f: sd for f, (_, sd) in FIDELITIES.items()}
        o = o[[seed_of[f] is None or sd == seed_of[f] for f, sd in zip(o["fidelity"], o["seed"])]]
        names = dict(zip(o["digest"], o["reward"]))
        s1 = _score1(setting)
        score1 = pd.Series(s1.values, index=[names[d] for d in s1.index])
        table = o.set_index(["reward", "fidelity", "seed"])[["q", "env_steps"]]
        return table, score1, [str(OUTCOMES.relative_to(ROOT)),
                               str((PC / f"{setting}_measurements.csv").relative_to(ROOT))]
    m = pd.read_csv(PC / f"{setting}_measurements.csv")
    c = pd.read_csv(PC / f"{setting}_costs.csv")
    fid = {"stage2": "ppo_500k", "stage3": "truth"}
    rows = []
    for _, r in m[m["ok"].astype(bool)].iterrows():
        for part in str(r["q_seeds"]).split(";"):
            seed, q = part.split(":")
            steps = c[(c["fidelity"] == r["fidelity"]) & (c["candidate"] == r["candidate"])
                      & (c["seed"] == int(seed))]["env_steps"]
            rows.append({"reward": r["candidate"], "fidelity": fid[r["fidelity"]],
                         "seed": int(seed), "q": float(q), "env_steps": int(steps.iloc[0])})
    t = pd.DataFrame(rows)
    t = t[(t["fidelity"] == "truth") | (t["seed"] == 0)]  # Stage II: seed 0, as the stage trains
    score1 = m.drop_duplicates("candidate").set_index("candidate")["score1"].astype(float)
    return (t.set_index(["reward", "fidelity", "seed"])[["q", "env_steps"]], score1,
            [str((PC / f"{setting}_{x}.csv").relative_to(ROOT)) for x in ("measurements", "costs")])


class Replay:
    """Recorded outcomes as a ``measure`` function; counts what each method spends."""

    def __init__(self, table: pd.DataFrame, select_seed: int):
        self.t, self.s = table, select_seed
        self.fidelities = frozenset(table.index.get_level_values("fidelity"))

    def key(self, fid: str, reward: str) -> tuple[str, str, int]:
        return reward, fid, self.s if fid == "truth" else 0

    def q(self, fid: str, reward: str) -> float:
        return float(self.t.loc[self.key(fid, reward), "q"])

    def cost(self, fid: str, reward: str) -> int:
        return int(self.t.loc[self.key(fid, reward), "env_steps"])

    def judge(self, reward: str) -> float:
        return float(self.t.loc[(reward, "truth", 1 - self.s), "q"])

    def has(self, fid: str) -> bool:
        return fid in self.fidelities


def fixed3(pool: list[str], rp: Replay, n2: int, n3: int) -> tuple[str, int]:
    """Stage II on Score1's top n2, Stage III on Stage II's top n3 (ties: Score1 order)."""
    top2 = pool[:n2]
    spent = sum(rp.cost("ppo_500k", r) for r in top2)
    q2 = {r: rp.q("ppo_500k", r) for r in top2}
    top3 = sorted(top2, key=lambda r: -q2[r])[:n3]  # stable: ties keep Score1 order
    spent += sum(rp.cost("truth", r) for r in top3)
    q3 = {r: rp.q("truth", r) for r in top3}
    return max(top3, key=lambda r: q3[r]), spent


def asha(pool: list[str], rp: Replay, ladder: tuple[str, ...], eta: int, budget: int):
    # the budget counts the recorded env-steps of one representative reward per rung (all equal
    # within a recipe up to rollout rounding: the first reward's)
    rungs = [Rung(f, rp.cost(f, pool[0])) for f in ladder]
    res = run_asha(pool, rungs, lambda c, k: rp.q(ladder[k], c),
                   ScheduleConfig(reduction_factor=eta, budget_env_steps=budget))
    return res


def evaluate_pool(pool: list[str], table: pd.DataFrame, n2: int, n3: int) -> list[dict]:
    rows = []
    for s in (0, 1):
        rp = Replay(table, s)
        judged = {r: rp.judge(r) for r in pool}
        best = max(judged.values())
        pick, budget = fixed3(pool, rp, n2, n3)
        base = {"select_seed": s, "pool": "|".join(pool), "n": len(pool)}

        def row(method: str, pick: str | None, spent: int, extra: dict | None = None) -> dict:
            q = judged[pick] if pick is not None else float("nan")
            return {**base, "method": method, "pick": pick, "env_steps": spent, "budget": budget,
                    "q": q, "regret": best - q, "is_oracle": bool(q >= best), **(extra or {})}

        rows.append(row("fixed3", pick, budget))
        for name, ladder in LADDERS.items():
            if not all(rp.has(f) for f in ladder):
                continue
            for eta in ETAS:
                res = asha(pool, rp, ladder, eta, budget)
                rows.append(row(f"asha-{name}-eta{eta}", res.pick, res.spent_env_steps,
                                {"top_measured": len(res.reached(len(ladder) - 1)),
                                 "seen": len({m.candidate for m in res.measurements})}))
        rows.append(row("score1_top", pool[0], rp.cost("truth", pool[0])))
        rows.append(row("oracle", max(pool, key=lambda r: judged[r]), 0))
        mean_q = float(np.mean(list(judged.values())))
        rows.append({**row("mean_pool", None, 0), "q": mean_q, "regret": best - mean_q,
                     "is_oracle": False})
    return rows


def summarise(rows: pd.DataFrame) -> pd.DataFrame:
    base = rows[rows["method"] == "fixed3"].set_index(["pool", "select_seed"])["q"]
    out = []
    for m, g in rows.groupby("method", sort=False):
        d = g.set_index(["pool", "select_seed"])["q"] - base.reindex(
            g.set_index(["pool", "select_seed"]).index)
        out.append({"method": m, "runs": len(g), "env_steps (M)": g["env_steps"].mean() / 1e6,
                    "judged q": g["q"].mean(), "regret": g["regret"].mean(),
                    "picks the best": g["is_oracle"].mean(),
                    "q - fixed3": d.mean(), "better / equal / worse than fixed3":
                    f"{(d > 1e-12).mean():.2f} / {(d.abs() <= 1e-12).mean():.2f} / "
                    f"{(d < -1e-12).mean():.2f}"})
    return pd.DataFrame(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--setting", default="random", choices=["random", "no_random"])
    ap.add_argument("--out", default=None, help="default benchmarks/results/multifidelity[/no_random]")
    ap.add_argument("--pool", type=int, default=12)
    ap.add_argument("--n2", type=int, default=8)
    ap.add_argument("--n3", type=int, default=2)
    ap.add_argument("--pools", type=int, default=300, help="subsets drawn (seeded)")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    table, score1, sources = load(a.setting)
    rewards = sorted(score1.index, key=lambda r: (-score1[r], r))  # Stage I order
    fids = sorted(set(table.index.get_level_values("fidelity")))
    missing = [(r, f) for r in rewards for f in fids
               if (r, f, 0) not in table.index or (f == "truth" and (r, f, 1) not in table.index)]
    if missing:
        raise SystemExit(f"rows missing in {sources}: {missing}")
    full = pd.DataFrame(evaluate_pool(rewards, table, a.n2, a.n3))
    rng = np.random.default_rng(a.seed)  # a seeded sample of the C(n, pool) subsets
    combos = list(itertools.combinations(range(len(rewards)), a.pool))
    take = sorted(rng.choice(len(combos), size=min(a.pools, len(combos)), replace=False))
    subs = [[rewards[i] for i in combos[j]] for j in take]  # each keeps Stage I order
    sub = pd.DataFrame([r for p in subs for r in evaluate_pool(p, table, a.n2, a.n3)])
    out = Path(a.out or ROOT / "benchmarks/results/multifidelity"
               / ("" if a.setting == "random" else a.setting))
    out.mkdir(parents=True, exist_ok=True)
    full.drop(columns=["pool"]).to_csv(out / "full_pool.csv", index=False)
    s_full, s_sub = summarise(full), summarise(sub)
    s_sub.to_csv(out / "table.csv", index=False)
    fmt = {"floatfmt": ".3f", "index": False}
    label = {"random": "w/ random", "no_random": "w/o random"}[a.setting]
    text = [f"# Multi-fidelity scheduling vs the three fixed stages (replay, {label})\n",
            f"Generated by `benchmarks/multifidelity.py --setting {a.setting}` from recorded "
            f"trainings only ({'; '.join(sources)}; Score1 under K1). "
            f"Selection with the truth's training seed s, judged by the other seed's q "
            f"(both s). Budget per run = fixed3's cost (N2 = {a.n2} at ppo_500k, N3 = {a.n3} "
            f"at truth); every ASHA run is capped at it. Reference rows (score1_top, oracle, "
            f"mean_pool) are not held to the budget.\n",
            f"## The full set ({len(rewards)} rewards), per selecting seed\n",
            full[["select_seed", "method", "pick", "env_steps", "q", "regret"]]
            .to_markdown(**fmt) + "\n",
            f"## {len(subs)} pools of {a.pool} of the {len(rewards)} rewards "
            f"(a seeded sample, seed {a.seed}, of the {len(combos)} subsets; x 2 selecting "
            f"seeds)\n",
            "The pools overlap: the spread says how much the comparison depends on which "
            "rewards are in the pool; it is not a confidence interval.\n",
            s_sub.to_markdown(**fmt) + "\n"]
    (out / "table.md").write_text("\n".join(text))
    print("\n".join(text))


if __name__ == "__main__":
    main()
