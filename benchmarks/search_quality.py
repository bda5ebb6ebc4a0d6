"""Search quality, not speed: does EvoNav's search find better rewards than cheaper baselines?

    .venv/bin/python benchmarks/search_quality.py stage1 [--seeds 0 1 2] [--libraries expert neutral]
                     [--dataset data/trajectories] [--scenarios 30] [--population 8] [--generations 5]
    .venv/bin/python benchmarks/search_quality.py train  [--preset laptop] [--train-seeds 0 1]
    .venv/bin/python benchmarks/search_quality.py refine [--seeds 0 1 2] [--finalists 4] [--rounds 3]
                     [--keep-rule paired_se|revert_z]
    .venv/bin/python benchmarks/search_quality.py table

(a) ``stage1``: per library and search seed, Stage I evolution (offline proposer, the stage's
    rules key) against *random sampling from the same proposer* (the seed plus random restarts)
    at an equal number of candidates; best Score1 of each. ``train`` then trains each best
    candidate under the Stage II recipe (training seeds ``--train-seeds``) and records its
    outcome (SR, CR, q = SR - CR), so Score1 gains can be checked against training.
(b) ``refine``: Stage II refinement of the top ``--finalists`` Stage I candidates for
    ``--rounds`` rounds against training the top ``finalists x rounds`` distinct Stage I
    candidates once each (equal training budget); each arm's winner is then retrained with
    fresh seeds (``--check-seeds``) so that the comparison is free of the winner's curse.
    ``--keep-rule`` picks the lineages' keep rule (default: the preset's ``stage2.keep_rule``;
    :mod:`evonav.search.keep`); runs of different rules go to different folders and rows.
    ``refine_history[-rule].csv`` gets the refined arm's versions and keep decisions (diff,
    se, margin per edit); ``--history-only`` rebuilds it from finished rounds without training.
(c) both offline libraries (``--libraries``).

Results go to ``out/search_quality/*.csv`` (one row per run, appended as they finish);
``table`` prints mean +- std over search seeds.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))

from evonav.llm.base import OpContext  # noqa: E402
from evonav.llm.offline import OfflineProposer  # noqa: E402
from evonav.rewards.builtin import SEED_REWARD_SOURCE  # noqa: E402
from evonav.search.population import Individual, rank_by_fitness  # noqa: E402
from evonav.search.score1 import RulesConfig  # noqa: E402
from evonav.search.stage1 import Stage1Config, Stage1Search, is_valid  # noqa: E402


def _append(path: Path, row: dict) -> None:
    old = pd.read_csv(path) if path.exists() else pd.DataFrame()
    pd.concat([old, pd.DataFrame([row])], ignore_index=True).to_csv(path, index=False)


def _rules(args: argparse.Namespace) -> RulesConfig:
    from evonav.params import load_preset

    return RulesConfig.from_dict(load_preset(args.preset)["stage1"].get("rules"))


def cmd_stage1(args: argparse.Namespace) -> None:
    from evonav.data.dataset import TrajectoryDataset
    from evonav.rewards.sandbox import SandboxPool
    from evonav.search.evaluate1 import DatasetEvaluator

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    ds = TrajectoryDataset.load(args.dataset, args.setting).subset(args.scenarios)
    rules = _rules(args)
    best_sources = json.loads((out / "best.json").read_text()) if (out / "best.json").exists() else {}
    with SandboxPool(args.workers) as pool:
        ev = DatasetEvaluator(ds, pool, rules)
        for lib in args.libraries:
            for seed in args.seeds:
                t0 = time.time()
                cfg = Stage1Config(population=args.population, generations=args.generations,
                                   seed=seed)
                folder = out / "runs" / f"{lib}-s{seed}"
                s = Stage1Search(cfg, OfflineProposer(seed=seed, library=lib), ev,
                                 SEED_REWARD_SOURCE, folder)
                s.write_outputs(s.run(), handoff=False)  # candidates.jsonl, read by `refine`
                evo = s.valid_candidates()
                n = len(s.history)
                # random sampling from the same proposer: the seed + n - 1 random restarts
                prop = OfflineProposer(seed=seed, library=lib)
                rand = [Individual(id="rnd-seed", generation=0, source=SEED_REWARD_SOURCE,
                                   func_name="compute_reward", operation="initial")]
                for k in range(1, n):
                    p = prop.random_restart(context=OpContext(stage="random", seed=seed * 100003 + k))
                    rand.append(Individual.from_proposal(p, f"rnd-{k:03d}", 0))
                ev([i for i in rand if not i.failed])
                rbest = rank_by_fitness([i for i in rand if is_valid(i)])
                seed_score = next(i.score for i in s.history if i.proposer == "seed")
                for method, best, count in (("evolution", evo[0], n), ("random", rbest[0], n)):
                    row = {"library": lib, "search_seed": seed, "method": method,
                           "candidates": count, "best_score1": round(best.score, 4),
                           "best_id": best.id, "seed_score1": round(seed_score, 4),
                           "gain_over_seed": round(best.score - seed_score, 4),
                           "valid": (len([i for i in s.history if is_valid(i)])
                                     if method == "evolution"
                                     else len([i for i in rand if is_valid(i)])),
                           "rules": rules.describe(), "scenarios": len(ds),
                           "wall_s": round(time.time() - t0, 1)}
                    print(json.dumps(row), flush=True)
                    _append(out / "stage1.csv", row)
                    best_sources[f"{lib}|{seed}|{method}"] = best.source
                (out / "best.json").write_text(json.dumps(best_sources, indent=1))


def _stage2_cfg(args: argparse.Namespace, seeds):
    from evonav.params import load_preset
    from evonav.search.stage2 import config_from_params

    cfg = config_from_params(load_preset(args.preset))
    return replace(cfg, rounds=1, train_seeds=tuple(seeds), workers=args.workers)


def _train_one(cfg, name: str, source: str, folder: Path) -> dict:
    from evonav.llm.factory import make_proposer
    from evonav.search.refine import RefineSearch

    ind = Individual(id=name, generation=0, source=source, func_name="compute_reward",
                     operation="initial")
    final, _ = RefineSearch(cfg, make_proposer({"llm": {"proposer": "offline"}}, None), [ind],
                            folder).run()
    m = final[0].metrics or {}
    return {"SR": m.get("SR"), "CR": m.get("CR"), "TR": m.get("TR"), "ITR": m.get("ITR"),
            "q": (m.get("SR") or 0.0) - (m.get("CR") or 0.0), "failed": final[0].failed}


def cmd_train(args: argparse.Namespace) -> None:
    out = Path(args.out)
    best = json.loads((out / "best.json").read_text())
    done = set()
    if (out / "stage1_trained.csv").exists():
        done = set(pd.read_csv(out / "stage1_trained.csv")["run"])
    cfg = _stage2_cfg(args, args.train_seeds)
    for run, src in best.items():
        if run in done or (args.only and run not in args.only):
            continue
        t0 = time.time()
        lib, seed, method = run.split("|")
        row = {"run": run, "library": lib, "search_seed": int(seed), "method": method,
               **_train_one(cfg, method, src, out / "train" / run.replace("|", "-")),
               "train_seeds": len(cfg.train_seeds), "train_steps": cfg.train_steps,
               "wall_s": round(time.time() - t0, 1)}
        print(json.dumps(row), flush=True)
        _append(out / "stage1_trained.csv", row)


HISTORY_COLS = ("round", "lineage", "id", "failed", "SR", "CR", "TR", "q", "q_se", "keep_against",
                "keep_diff", "keep_se", "keep_margin", "keep_pairs", "kept", "next_base")


def _write_history(path: Path, lib: str, seed: int, hist: pd.DataFrame) -> None:
    """The refined arm's versions and keep decisions, one row each; replaces this run's rows."""
    old = pd.read_csv(path) if path.exists() else pd.DataFrame(columns=["library", "search_seed"])
    old = old[~((old["library"] == lib) & (old["search_seed"] == seed))]
    new = hist[list(HISTORY_COLS)].assign(library=lib, search_seed=seed)
    new = new[["library", "search_seed", *HISTORY_COLS]]
    pd.concat([old, new] if len(old) else [new], ignore_index=True).to_csv(path, index=False)


def cmd_refine(args: argparse.Namespace) -> None:
    """(b): refinement vs unrefined finalists at an equal number of trainings."""
    from evonav.llm.base import fallback_order
    from evonav.llm.factory import make_proposer
    from evonav.search.refine import RefineSearch
    from evonav.search.stage1 import load_candidates

    out = Path(args.out)
    for lib in args.libraries:
        for seed in args.seeds:
            run = out / "runs" / f"{lib}-s{seed}"
            if not (run / "candidates.jsonl").exists():
                raise SystemExit(f"{run / 'candidates.jsonl'} is missing: run `stage1` with the same "
                                 f"--out, --libraries and --seeds first")
            cands = [i for i in load_candidates(run / "candidates.jsonl") if is_valid(i)]
            seen, pool = set(), []
            for i in rank_by_fitness(cands):
                if i.digest not in seen:
                    seen.add(i.digest)
                    pool.append(i)
            budget = args.finalists * args.rounds
            t0 = time.time()
            cfg = replace(_stage2_cfg(args, args.train_seeds), rounds=args.rounds)
            if args.keep_rule:
                cfg = replace(cfg, keep_rule=args.keep_rule)
            prop = OfflineProposer(seed=seed, library=lib)
            tag = "" if cfg.keep_rule == "revert_z" else f"-{cfg.keep_rule}"
            ref = RefineSearch(cfg, prop, pool[: args.finalists],
                               out / "refine" / f"{lib}-s{seed}{tag}")
            if args.history_only:
                missing = [g for g in range(cfg.rounds)
                           if not (ref._round_dir(g) / "round.json").exists()]
                if missing:
                    raise SystemExit(f"--history-only: {ref.outdir} lacks rounds {missing}; "
                                     f"run `refine` without it first")
            rfinal, _ = ref.run()
            hist = ref.history_table()
            kept = int(hist.loc[hist["round"] > 0, "kept"].astype(bool).sum())
            _write_history(out / f"refine_history{tag}.csv", lib, seed, hist)
            if args.history_only:
                continue
            flat = replace(cfg, rounds=1)
            unr = RefineSearch(flat, make_proposer({"llm": {"proposer": "offline"}}, None),
                               pool[:budget], out / "unrefined" / f"{lib}-s{seed}")
            ufinal, _ = unr.run()
            order = fallback_order([i.id for i in ufinal if i.metrics],
                                   [i.metrics for i in ufinal if i.metrics])
            uwin = {i.id: i for i in ufinal}[order[0]]
            check = _stage2_cfg(args, args.check_seeds)
            for arm, win, trainings in (("refined", rfinal[0], len(ref.costs) // len(cfg.train_seeds)),
                                        ("unrefined", uwin, len(unr.costs) // len(cfg.train_seeds))):
                fresh = _train_one(check, arm, win.source, out / "check" / f"{lib}-s{seed}-{arm}")
                row = {"library": lib, "search_seed": seed, "arm": arm, "trainings": trainings,
                       "budget": budget, "winner": win.id, "keep_rule": cfg.keep_rule,
                       "kept_edits": kept if arm == "refined" else None,
                       "selected_q_se": (win.extra.get("score") or {}).get("q_se"),
                       "selected_q": (win.metrics or {}).get("SR", 0) - (win.metrics or {}).get("CR", 0),
                       **{f"fresh_{k}": v for k, v in fresh.items()},
                       "wall_s": round(time.time() - t0, 1)}
                print(json.dumps(row), flush=True)
                _append(out / "refine.csv", row)


def cmd_table(args: argparse.Namespace) -> None:
    out = Path(args.out)
    for name, by, cols in (("stage1", ["library", "method"], ["best_score1", "gain_over_seed", "candidates"]),
                           ("stage1_trained", ["library", "method"], ["SR", "CR", "q"]),
                           ("refine", ["library", "arm"], ["selected_q", "fresh_SR", "fresh_CR", "fresh_q"])):
        p = out / f"{name}.csv"
        if not p.exists():
            print(f"## {name}: not measured\n")
            continue
        df = pd.read_csv(p)
        if name == "refine" and "keep_rule" in df:
            df["keep_rule"] = df["keep_rule"].fillna("revert_z")  # rows from before the option
            by = ["keep_rule", *by]
        g = df.groupby(by)[cols].agg(["mean", "std", "count"]).round(3)
        print(f"## {name}\n\n{g.to_markdown()}\n\n{df.to_markdown(index=False)}\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/search_quality")
    ap.add_argument("--preset", default="laptop")
    ap.add_argument("--workers", type=int, default=1)
    sub = ap.add_subparsers(dest="cmd", required=True)
    a = sub.add_parser("stage1")
    a.add_argument("--dataset", default="data/trajectories")
    a.add_argument("--setting", default="random")
    a.add_argument("--scenarios", type=int, default=30)
    a.add_argument("--population", type=int, default=8)
    a.add_argument("--generations", type=int, default=5)
    for p in (a,):
        p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
        p.add_argument("--libraries", nargs="+", default=["expert", "neutral"])
    b = sub.add_parser("train")
    b.add_argument("--train-seeds", type=int, nargs="+", default=[0, 1])
    b.add_argument("--only", nargs="*", default=None)
    c = sub.add_parser("refine")
    c.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    c.add_argument("--libraries", nargs="+", default=["expert", "neutral"])
    c.add_argument("--finalists", type=int, default=4)
    c.add_argument("--rounds", type=int, default=3)
    c.add_argument("--train-seeds", type=int, nargs="+", default=[0])
    c.add_argument("--check-seeds", type=int, nargs="+", default=[100, 101])
    c.add_argument("--keep-rule", choices=["paired_se", "revert_z"], default=None,
                   help="the lineages' keep rule (default: the preset's stage2.keep_rule)")
    c.add_argument("--history-only", action="store_true",
                   help="rebuild refine_history*.csv from finished rounds; train nothing")
    sub.add_parser("table")
    args = ap.parse_args()
    {"stage1": cmd_stage1, "train": cmd_train, "refine": cmd_refine,
     "table": cmd_table}[args.cmd](args)


if __name__ == "__main__":
    main()
