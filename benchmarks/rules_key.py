"""Choose Stage I's rules key by what it predicts: Score1 of a fixed, diverse reward set
(``evonav/search/reward_set.py``) under each candidate key, against the outcome of actually training
each reward (Stage II and/or Stage III recipe of a preset, several training seeds).

    .venv/bin/python benchmarks/rules_key.py score  [--dataset data/trajectories] [--setting random]
    .venv/bin/python benchmarks/rules_key.py train  --recipe stage2 [--seeds 0 1] [--preset laptop]
                                                    [--only NAME ...] [--steps K]
    .venv/bin/python benchmarks/rules_key.py table  [--write-doc docs/score1.md]
    .venv/bin/python benchmarks/rules_key.py score --set extended   # the 32 rewards of issue 27
    .venv/bin/python benchmarks/rules_key.py oos    [--store benchmarks/results/fidelity_sweep/outcomes]
                                                    [--md benchmarks/results/rules_key_oos.md]

``score`` writes ``<out>/score1.csv`` (reward x key); ``train`` trains every reward through the
project's training path (:class:`evonav.search.refine.RefineSearch`, one round, i.e.
``evonav.rl.workers.run_trainings``; resumable: finished trainings are kept in
``<out>/<recipe>/``) and writes ``<out>/<recipe>.csv`` (per reward: SR, CR, TR, NT, ITR, SD,
q = SR - CR, mean over seeds); ``table`` prints and (optionally) writes the Spearman correlation
of each key's Score1 with each measured outcome, and the Score1 of the seed, CrowdNav++ and
seed + safety term under each key. Default output folder: ``out/rules_key``.

``oos`` (issue 27): the out-of-sample choice. ``score --set extended`` scores the 32 rewards of
``reward_set.extended_set``; their ground truth (the Stage III recipe at its final budget, seeds
0 and 1, q = SR - CR at H = 20) is read from the fidelity sweep's outcome store
(``benchmarks/fidelity_sweep.py truth --set all``), keyed by code digest and recipe. The key is
chosen on the selection half of ``reward_set.split_halves`` only (``benchmarks/key_choice.py``:
highest Spearman, and among keys within its interval one that keeps the seed off the ceiling
and does not penalise a safety term), and its Spearman on the held-out half is reported with a
bootstrap interval; as a check, the same rule with the halves swapped.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.stats import spearmanr

sys.path.insert(0, str(Path(__file__).resolve().parent))
from evonav.search.reward_set import extended_set, reward_set, split_halves  # noqa: E402

from evonav.search.score1 import (K6_BINS, K6_KEY, LITERAL_KEY, OUTCOME_KEY,  # noqa: E402
                                  RulesConfig, Score1)

#: The candidate keys: name -> RulesConfig (see docs/score1.md).
KEYS: dict[str, RulesConfig] = {
    "K1 outcome>progress (old default)": RulesConfig(key=OUTCOME_KEY, bins=()),
    "K2 literal success>progress>collision": RulesConfig(key=LITERAL_KEY, bins=()),
    "K3 outcome>intrusion>progress": RulesConfig(
        key=("succeeded", "not_collided", "neg_intrusion", "progress"),
        bins=(("neg_intrusion", 0.5),)),
    "K4 outcome>progress[0.5]>intrusion>gap": RulesConfig(
        key=("succeeded", "not_collided", "progress", "neg_intrusion", "min_gap"),
        bins=(("min_gap", 0.1), ("neg_intrusion", 0.5), ("progress", 0.5))),
    "K5 outcome>progress[0.5]>gap>intrusion": RulesConfig(
        key=("succeeded", "not_collided", "progress", "min_gap", "neg_intrusion"),
        bins=(("min_gap", 0.1), ("progress", 0.5))),
    "K6 outcome>progress[1]>intrusion>gap>time": RulesConfig(key=K6_KEY, bins=K6_BINS),
    "K7 outcome>time[1]>progress[0.5]>intrusion": RulesConfig(
        key=("succeeded", "not_collided", "neg_time", "progress", "neg_intrusion"),
        bins=(("neg_time", 1.0), ("progress", 0.5))),
}


def cmd_score(args: argparse.Namespace) -> None:
    from evonav.data.dataset import TrajectoryDataset
    from evonav.rewards.episodes import EpisodeBatch
    from evonav.rewards.sandbox import SandboxPool

    ds = TrajectoryDataset.load(args.dataset, args.setting)
    if args.scenarios:
        ds = ds.subset(args.scenarios)
    rs = extended_set() if args.set == "extended" else reward_set()
    frames = ds.scenario_frames()
    scorers = {k: Score1(frames, cfg) for k, cfg in KEYS.items()}
    batch = EpisodeBatch.from_records(ds.episodes())
    t0 = time.time()
    with SandboxPool(args.workers) as pool:
        res = pool.evaluate_many(list(rs.values()), batch, None)
    rows = []
    for name, r in zip(rs, res):
        if r.error is not None:
            raise RuntimeError(f"{name} failed on the dataset: {r.error.feedback()}")
        grouped = ds.group(r.rewards)
        row = {"reward": name}
        row.update({k: round(float(s(grouped)[0]), 4) for k, s in scorers.items()})
        rows.append(row)
    df = pd.DataFrame(rows)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    df.to_csv(out / "score1.csv", index=False)
    (out / "score1_meta.json").write_text(json.dumps(
        {"dataset": str(args.dataset), "setting": args.setting, "set": args.set, "scenarios": len(ds),
         "frames": ds.num_frames(), "keys": {k: v.describe() for k, v in KEYS.items()},
         "seconds": round(time.time() - t0, 1)}, indent=2))
    print(df.to_string(index=False))


def cmd_train(args: argparse.Namespace) -> None:
    from evonav.llm.factory import make_proposer
    from evonav.params import load_preset
    from evonav.search.population import Individual
    from evonav.search.refine import RefineSearch
    from evonav.search.stage2 import config_from_params as s2
    from evonav.search.stage3 import config_from_params as s3

    params = load_preset(args.preset)
    base = (s2 if args.recipe == "stage2" else s3)(params)
    from dataclasses import replace
    cfg = replace(base, rounds=1, train_seeds=tuple(args.seeds), workers=args.workers,
                  **({"train_steps": args.steps} if args.steps else {}),
                  **({"eval_episodes": args.episodes} if args.episodes else {}),
                  **({"human_nums": tuple(base.human_nums[:1])} if args.one_h else {}))
    rs = reward_set()
    names = [n for n in rs if not args.only or n in args.only]
    out = Path(args.out) / (args.recipe + (f"_{args.tag}" if args.tag else ""))
    rows = []
    for name in names:  # one reward at a time: results land as they come, resumable
        ind = Individual(id=name, generation=0, source=rs[name], func_name="compute_reward",
                         operation="initial")
        folder = out / name.replace("+", "_")
        t0 = time.time()
        search = RefineSearch(cfg, make_proposer({"llm": {"proposer": "offline"}}, None),
                              [ind], folder, log=print)
        final, _ = search.run()
        m = final[0].metrics or {}
        row = {"reward": name, **{k: m.get(k) for k in ("SR", "CR", "TR", "NT", "PL", "ITR", "SD")},
               "failed": final[0].failed, "seeds": len(cfg.train_seeds),
               "train_steps": cfg.train_steps, "episodes": cfg.eval_episodes,
               "wall_s": round(time.time() - t0, 1)}
        row["q"] = (row["SR"] or 0.0) - (row["CR"] or 0.0)
        rows.append(row)
        print(json.dumps(row), flush=True)
        prev = out.with_suffix(".csv")
        old = pd.read_csv(prev) if prev.exists() else pd.DataFrame()
        if len(old):
            old = old[old["reward"] != name]
        pd.concat([old, pd.DataFrame([row])], ignore_index=True).to_csv(prev, index=False)
    (out / "config.json").write_text(json.dumps(cfg.fingerprint(), indent=2, default=str))


def spearman_table(score: pd.DataFrame, outcomes: dict[str, pd.DataFrame]) -> pd.DataFrame:
    rows = []
    for key in KEYS:
        row = {"key": key, "rules": KEYS[key].describe()}
        for oname, o in outcomes.items():
            j = score.merge(o, on="reward")
            j = j[~j["failed"].astype(bool)] if "failed" in j else j
            for col in ("q", "SR"):
                if len(j) < 3:
                    row[f"{oname} {col} (n={len(j)})"] = "n/a"
                    continue
                r = spearmanr(j[key], j[col])
                rng = np.random.default_rng(0)
                boot = []
                for _ in range(2000):  # bootstrap over rewards: how stable is the correlation?
                    k = rng.integers(0, len(j), len(j))
                    if len(set(k)) >= 3:
                        boot.append(spearmanr(j[key].to_numpy()[k], j[col].to_numpy()[k]).statistic)
                lo, hi = np.nanpercentile(boot, [2.5, 97.5])
                row[f"{oname} {col} (n={len(j)})"] = (f"{r.statistic:.3f} (p={r.pvalue:.2f}, "
                                                      f"95% CI {lo:.2f}..{hi:.2f})")
        rows.append(row)
    return pd.DataFrame(rows)


MARKER = "<!-- below: generated by benchmarks/rules_key.py table -->"


def cmd_table(args: argparse.Namespace) -> None:
    out = Path(args.out)
    score = pd.read_csv(out / "score1.csv")
    outcomes = {p.stem: pd.read_csv(p) for p in sorted(out.glob("stage*.csv"))}
    sp = spearman_table(score, outcomes)
    anchors = score.set_index("reward").loc[[r for r in ("seed", "crowdnav", "seed+safety_exp",
                                                         "seed+intrusion", "full_safe",
                                                         "full_unsafe") if r in set(score["reward"])]]
    text = ["## Spearman of Score1 (per key) with the trained outcome, over the reward set", "",
            sp.to_markdown(index=False), "",
            "## Score1 of anchors under each key", "", anchors.T.to_markdown(), ""]
    for name, o in outcomes.items():
        text += [f"## Outcomes: {name}", "", o.to_markdown(index=False, floatfmt=".3f"), ""]
    text += ["## Score1 of the whole set", "", score.to_markdown(index=False), ""]
    print("\n".join(text))
    if args.write_doc:  # replace everything after the marker, keep the hand-written part
        doc = Path(args.write_doc)
        head = doc.read_text().split(MARKER)[0] if doc.exists() else ""
        doc.write_text(head + MARKER + "\n\n" + "\n".join(text))


def truth_q(store_dir: str | Path, preset: str, setting: str, seeds, *, scale: float = 1.0,
            episode_scale: float = 1.0) -> pd.Series:
    """The truth q per reward name of the extended set: mean over ``seeds`` of the stored
    outcome rows of the fidelity sweep's truth recipe (rewards missing a seed are left out)."""
    import fidelity_sweep as fs

    from evonav.search.outcome_store import OutcomeStore, recipe_key
    from evonav.search.population import source_digest

    params = fs.load_params(argparse.Namespace(preset=preset, setting=setting))
    cfg = fs.truth_cfg(params, tuple(seeds), scale=scale, episode_scale=episode_scale)
    rows = OutcomeStore(store_dir).rows(recipe_key(cfg))
    rows = rows[rows["seed"].isin(cfg.train_seeds)]
    out = {}
    for name, src in extended_set().items():
        r = rows[rows["digest"] == source_digest(src)]
        if set(r["seed"]) == set(cfg.train_seeds):
            out[name] = float(r["q"].mean())
    return pd.Series(out, dtype=float)


def _rel(path) -> str:
    """``path`` relative to the repository root when it lies inside it (tables stay portable)."""
    root = Path(__file__).resolve().parents[1]
    p = Path(path).resolve()
    return str(p.relative_to(root)) if p.is_relative_to(root) else str(path)


def cmd_oos(args: argparse.Namespace) -> None:
    from key_choice import oos_table

    score = pd.read_csv(Path(args.out) / "score1.csv").set_index("reward")
    q = truth_q(args.store, args.preset, args.setting, args.truth_seeds, scale=args.truth_scale,
                episode_scale=args.truth_episode_scale)
    split = split_halves()
    missing = [r for r in split["selection"] + split["heldout"] if r not in score.index]
    if missing:
        raise SystemExit(f"score1.csv lacks {missing}: run `score --set extended` first")
    keys = list(KEYS)
    try:
        table, choice = oos_table(score, q, split, keys, n_resamples=args.bootstrap, seed=args.seed)
    except ValueError as e:
        raise SystemExit(f"no out-of-sample choice: {e} ({len(q)} rewards with a truth)") from None
    try:
        swapped, sw = oos_table(score, q, {"selection": split["heldout"],
                                           "heldout": split["selection"]},
                                keys, n_resamples=args.bootstrap, seed=args.seed)
    except ValueError as e:
        swapped, sw = None, str(e)
    row = table.set_index("key").loc[choice.key]
    def fmt(r: float, lo: float, hi: float) -> str:
        if not np.isfinite(r):
            return "n/a"
        return f"{r:.2f} [{lo:.2f}, {hi:.2f}]" if np.isfinite(lo) else f"{r:.2f} [no interval]"

    cis = {c: [fmt(*x) for x in zip(table[f"{c} rho"], table[f"{a} lo"], table[f"{a} hi"])]
           for c, a in (("selection", "sel"), ("held-out", "held"))}
    t = pd.DataFrame({"key": table["key"], "selection rho [95% CI]": cis["selection"],
                      "held-out rho [95% CI]": cis["held-out"],
                      "seed Score1": table["seed Score1"].round(4),
                      "headroom": table["headroom"].round(4),
                      **{c: table[c] for c in ("seed off ceiling", "safety not penalised",
                                               "tied with best", "chosen")}})
    text = ["## Rules key chosen out of sample", "",
            f"Truth: {len(q)} of 32 rewards measured (Stage III recipe at its final budget, seeds "
            f"{list(args.truth_seeds)}, q = SR - CR at H = 20, mean of the seeds; store "
            f"{_rel(args.store)}). Split fixed before scoring (reward_set.split_halves): selection "
            f"{row['n_sel']} with truth, held-out {row['n_held']} with truth. Intervals: seeded "
            f"percentile bootstrap over rewards ({args.bootstrap} resamples, seed {args.seed}).", "",
            f"**Chosen on the selection half: {choice.key}** -- {choice.reason}. "
            f"Held-out Spearman: **{fmt(row['held-out rho'], row['held lo'], row['held hi'])}**.", "",
            t.to_markdown(index=False), "",
            (f"Check, halves swapped: the rule picks {sw.key}; its Spearman on the other half is "
             f"{fmt(*swapped.set_index('key').loc[sw.key, ['held-out rho', 'held lo', 'held hi']])}."
             if swapped is not None else f"Check, halves swapped: n/a ({sw})."), "",
            f"Selection half: {', '.join(split['selection'])}", "",
            f"Held-out half: {', '.join(split['heldout'])}", ""]
    print("\n".join(text))
    if args.md:
        Path(args.md).parent.mkdir(parents=True, exist_ok=True)
        Path(args.md).write_text("\n".join(text))
        table.to_csv(Path(args.md).with_suffix(".csv"), index=False)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/rules_key")
    sub = ap.add_subparsers(dest="cmd", required=True)
    a = sub.add_parser("score")
    a.add_argument("--dataset", default="data/trajectories")
    a.add_argument("--setting", default="random")
    a.add_argument("--scenarios", type=int, default=None)
    a.add_argument("--workers", type=int, default=1)
    a.add_argument("--set", choices=("original", "extended"), default="original",
                   help="original: the 16 rewards of reward_set(); extended: the 32 of issue 27")
    b = sub.add_parser("train")
    b.add_argument("--recipe", choices=("stage2", "stage3"), default="stage2")
    b.add_argument("--preset", default="laptop")
    b.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    b.add_argument("--workers", type=int, default=1)
    b.add_argument("--steps", type=int, default=None, help="override K (say so in the table)")
    b.add_argument("--episodes", type=int, default=None, help="override E")
    b.add_argument("--one-h", action="store_true", help="evaluate at the training crowd size only")
    b.add_argument("--tag", default="", help="suffix of the output name (e.g. for --steps)")
    b.add_argument("--only", nargs="*", default=None)
    c = sub.add_parser("table")
    c.add_argument("--write-doc", default=None)
    d = sub.add_parser("oos")
    d.add_argument("--store", default=str(Path(__file__).resolve().parent / "results"
                                          / "fidelity_sweep" / "outcomes"))
    d.add_argument("--preset", default="laptop")
    d.add_argument("--setting", default="random")
    d.add_argument("--truth-seeds", type=int, nargs="+", default=[0, 1])
    d.add_argument("--truth-scale", type=float, default=1.0,
                   help="the --scale of a proof run of fidelity_sweep.py truth (default: 1, K3)")
    d.add_argument("--truth-episode-scale", type=float, default=1.0,
                   help="likewise its --episode-scale")
    d.add_argument("--bootstrap", type=int, default=2000)
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--md", default=None, help="write the table here (and a .csv beside it)")
    args = ap.parse_args()
    {"score": cmd_score, "train": cmd_train, "table": cmd_table, "oos": cmd_oos}[args.cmd](args)


if __name__ == "__main__":
    main()
