"""Which cheap fidelity predicts full training? Train the fidelity set (16 rewards,
``evonav/search/reward_set.py``) at a grid of cheap fidelities and at the ground truth, and report
per fidelity its measured cost and its Spearman rho with the truth (issue 27, item 1).

    .venv/bin/python benchmarks/fidelity_sweep.py list
    .venv/bin/python benchmarks/fidelity_sweep.py truth [--set fidelity|all] [--seeds 0 1]
    .venv/bin/python benchmarks/fidelity_sweep.py train --fidelity NAME [NAME ...] | all
    .venv/bin/python benchmarks/fidelity_sweep.py table [--md PATH]

Common options: ``--preset laptop --setting random --workers 2 --out DIR --runs DIR``;
``--scale F`` / ``--episode-scale G`` multiply every K / E (a tiny proof run that keeps the
fidelities apart: write it elsewhere with ``--out`` / ``--runs``; its recipe keys differ anyway);
``truth`` / ``train`` take ``--only NAME ...`` / ``--shard K/N`` to restrict the rewards (two
processes with ``--workers 1`` and shards 0/2, 1/2 keep both cores busy, evaluations included).

**Ground truth** (``truth``): the preset's Stage III recipe at its final budget (laptop:
``ppo_crowd_e1`` / ``crowdnav_laptop_w64``, crowd curriculum ``0:5;20%:10;40%:20``, K3 = 2M), each
reward trained with seeds 0 and 1, evaluated on E3 = 100 full-length episodes of the ``stage3``
manifest at H = 20; truth q = SR - CR at H = 20, mean of the seeds. ``--set all`` measures all
32 rewards of the extended set (the out-of-sample rules-key table needs them).

**Fidelities** (:data:`FIDELITIES`): the A2C proxy (Stage II recipe: ``a2c_proxy`` / ``proxy_a2c``,
trained and evaluated at H = 5, horizon T_short = 100 with outcomes counted at the full episode
length, ``stage2`` manifest) with other env-steps, seeds, evaluation episodes, horizons and crowd
sizes; and the Stage III recipe at low budgets (its curriculum scaled to K, evaluated at H = 20 on
full-length episodes of the ``stage3`` manifest), also trained and evaluated at 5 humans without a
curriculum. A fidelity's q is SR - CR at its own evaluated H, mean over its seeds.

Everything goes through the project's training path (:func:`evonav.search.outcome_store.measure_per_seed`:
``default_train`` -> ``run_trainings`` with checkpoints, ``default_evaluate``); one row per
reward x recipe x seed lands in ``<out>/outcomes/<recipe>/<digest>-s<seed>.json`` as it finishes
(resumable: finished rows are skipped, finished trainings are reused from ``<runs>``; recipes
differing only in seeds or evaluation share their trainings). ``table`` writes ``table.md``,
``table.csv`` and ``meta.json`` to ``<out>`` (``<out>/<setting>`` for a setting other than
``random``) and ``outcomes.csv`` (every row of both settings, with reward names) to ``<out>``;
the choice rule is
:func:`evonav.search.fidelity_choice.choose_fidelity` (cheapest fidelity with rho lower bound
> 0 and rho >= 0.6, else the best one found, said so).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fidelity_stats import fidelity_rows, rho_diff_ci, seed_noise  # noqa: E402,F401
from key_choice import rho_ci  # noqa: E402
from evonav.search.reward_set import FIDELITY_SET, extended_set, set_digest  # noqa: E402

from evonav.search.fidelity_choice import FidelityScore, choose_fidelity  # noqa: E402
from evonav.search.outcome_store import (OutcomeStore, describe_recipe,  # noqa: E402
                                         measure_per_seed, recipe_key)

RESULTS = Path(__file__).resolve().parent / "results" / "fidelity_sweep"

#: name -> how it departs from its base recipe ("stage2" = the A2C proxy, "stage3" = the
#: Stage III recipe): K env-steps, training seeds, E episodes, horizon ("stage" = the base's;
#: "short": outcomes at T_short; "full": no short horizon), H (train + eval crowd; None = the
#: base's), crowd ("stage" = the base's schedule; None = every env at H).
FIDELITIES: dict[str, dict[str, Any]] = {
    "a2c_40k": dict(base="stage2", steps=40_000, seeds=(0,), episodes=50,
                    what="the Stage II default (K2 40k, 1 seed, E2 50, T_short 100, H 5)"),
    "a2c_40k_x2": dict(base="stage2", steps=40_000, seeds=(0, 1), episodes=50, what="2 seeds"),
    "a2c_40k_x3": dict(base="stage2", steps=40_000, seeds=(0, 1, 2), episodes=50, what="3 seeds"),
    "a2c_40k_e25": dict(base="stage2", steps=40_000, seeds=(0,), episodes=25, what="E 25"),
    "a2c_40k_e100": dict(base="stage2", steps=40_000, seeds=(0,), episodes=100, what="E 100"),
    "a2c_40k_short": dict(base="stage2", steps=40_000, seeds=(0,), episodes=50, horizon="short",
                          what="outcomes at T_short (a running episode is a timeout)"),
    "a2c_40k_full": dict(base="stage2", steps=40_000, seeds=(0,), episodes=50, horizon="full",
                         what="full-length evaluation (no T_short)"),
    "a2c_10k": dict(base="stage2", steps=10_000, seeds=(0,), episodes=50, what="K 10k"),
    "a2c_160k": dict(base="stage2", steps=160_000, seeds=(0,), episodes=50, what="K 160k"),
    "a2c_40k_h20": dict(base="stage2", steps=40_000, seeds=(0,), episodes=50, H=20,
                        what="trained and evaluated at 20 humans"),
    "ppo_100k": dict(base="stage3", steps=100_000, seeds=(0,), episodes=50,
                     what="Stage III recipe, K 100k, 1 seed, E 50, H 20"),
    "ppo_250k": dict(base="stage3", steps=250_000, seeds=(0,), episodes=50, what="K 250k"),
    "ppo_250k_x2": dict(base="stage3", steps=250_000, seeds=(0, 1), episodes=50,
                        what="K 250k, 2 seeds"),
    "ppo_250k_e100": dict(base="stage3", steps=250_000, seeds=(0,), episodes=100,
                          what="K 250k, E 100"),
    "ppo_500k": dict(base="stage3", steps=500_000, seeds=(0,), episodes=50, what="K 500k"),
    "ppo_500k_x2": dict(base="stage3", steps=500_000, seeds=(0, 1), episodes=50,
                        what="K 500k, 2 seeds"),
    "ppo_250k_h5": dict(base="stage3", steps=250_000, seeds=(0,), episodes=50, H=5, crowd=None,
                        what="K 250k, trained and evaluated at 5 humans, no curriculum"),
    # the same trainings evaluated on the stage2 manifest, whose scenarios the truth (stage3
    # manifest) does not share: the fair comparison with the A2C rows (column shares_truth)
    "ppo_100k_m2": dict(base="stage3", steps=100_000, seeds=(0,), episodes=50, manifest="stage2",
                        what="K 100k, stage2 manifest"),
    "ppo_250k_m2": dict(base="stage3", steps=250_000, seeds=(0,), episodes=50, manifest="stage2",
                        what="K 250k, stage2 manifest"),
    "ppo_250k_x2_m2": dict(base="stage3", steps=250_000, seeds=(0, 1), episodes=50,
                           manifest="stage2", what="K 250k, 2 seeds, stage2 manifest"),
    "ppo_500k_m2": dict(base="stage3", steps=500_000, seeds=(0,), episodes=50, manifest="stage2",
                        what="K 500k, stage2 manifest (Stage II's default since issue 27)"),
    "ppo_500k_x2_m2": dict(base="stage3", steps=500_000, seeds=(0, 1), episodes=50,
                           manifest="stage2", what="K 500k, 2 seeds, stage2 manifest"),
    "ppo_250k_h5_m2": dict(base="stage3", steps=250_000, seeds=(0,), episodes=50, H=5, crowd=None,
                           manifest="stage2", what="K 250k at 5 humans, stage2 manifest"),
}

# Why the ``_m2`` rows exist: a Stage III-recipe fidelity evaluated on its base's manifest
# (``stage3``, episodes 0-49) is scored on half of the truth's own 100 episodes, so the two share
# the scenario draw and its noise; measured, that lifts rho (ppo_500k seed 1: 0.58 on stage3[0:50]
# against 0.14 on stage2[0:50], the same models). Such rows are shown (shares_truth) but do not
# compete in the choice rule; the A2C rows and the ``_m2`` rows are evaluated on scenarios the
# truth never sees.

#: The fidelity of the Stage II default before the sweep (the one each other is compared with).
DEFAULT_FIDELITY = "a2c_40k"


def train_cpu_s(cfg, rates) -> float:
    """Estimated CPU seconds of one training of ``cfg`` on a candidate reward, from the plan's
    ``rates`` (:class:`evonav.report.plan_rates.Rates`: ``train_cpu_candidate`` where measured,
    else ``train_cpu``)."""
    algo = cfg.algo if isinstance(cfg.algo, str) else "custom"
    pol = cfg.policy if isinstance(cfg.policy, str) else "custom"
    return cfg.train_steps / rates.train_cpu(algo, pol, int(cfg.human_nums[-1]), candidate=True)


def load_params(args: argparse.Namespace) -> dict[str, Any]:
    from evonav.params import load_preset

    p = load_preset(args.preset)
    p["sim"] = {**dict(p.get("sim") or {}), "setting": args.setting}  # as the search stages do
    return p


#: The A2C proxy, Stage II's laptop recipe when the sweep was measured: the fidelities on base
#: "stage2" keep it whatever the preset's Stage II is now (since issue 27 the laptop Stage II is
#: the sweep's choice, ppo_500k), so their recipe keys, and the stored rows, stay theirs.
A2C_PROXY = {"algo": "a2c_proxy", "policy": "proxy_a2c", "human_num": 5, "crowd": None,
             "horizon_steps": 100, "outcome_horizon": "full"}


def fidelity_cfg(params: dict[str, Any], spec: dict[str, Any], *, workers: int | None = None,
                 scale: float = 1.0, episode_scale: float = 1.0):
    """The RefineConfig of one fidelity (:data:`FIDELITIES` entry) of ``params``; ``scale`` /
    ``episode_scale`` multiply its K env-steps / E episodes (proof runs; rounded, at least 1).
    Base "stage2" is the A2C proxy (:data:`A2C_PROXY`), base "stage3" the preset's Stage III."""
    from evonav.search.fidelity import fidelity_config

    if spec["base"] == "stage2":
        params = {**params, "stage2": {**params["stage2"], **A2C_PROXY}}
    cfg = fidelity_config(params, spec["base"], train_steps=max(1, round(spec["steps"] * scale)),
                          train_seeds=spec["seeds"],
                          eval_episodes=max(1, round(spec["episodes"] * episode_scale)),
                          workers=workers)
    ch: dict[str, Any] = {}
    hz = spec.get("horizon", "stage")
    if hz == "full":
        ch["horizon_steps"] = None
    elif hz == "short":
        ch["outcome_horizon"] = "short"
    if spec.get("H"):
        ch["human_nums"] = (int(spec["H"]),)
    if "crowd" in spec and spec["crowd"] != "stage":
        ch["crowd"] = spec["crowd"]
    if spec.get("manifest"):
        ch["stage"] = spec["manifest"]  # the evaluation manifest (training does not read it)
    return dataclasses.replace(cfg, **ch) if ch else cfg


def truth_cfg(params: dict[str, Any], seeds=(0, 1), *, workers: int | None = None,
              scale: float = 1.0, episode_scale: float = 1.0):
    """The ground truth: the Stage III recipe at its final budget (K3, E3), H = its training
    crowd size (laptop 20), full-length episodes, ``seeds``."""
    s3 = params["stage3"]
    return fidelity_cfg(params, dict(base="stage3", steps=int(s3["train_steps"]), seeds=tuple(seeds),
                                     episodes=int(s3["eval_episodes"])),
                        workers=workers, scale=scale, episode_scale=episode_scale)


def _rewards(args: argparse.Namespace) -> dict[str, str]:
    """The rewards to measure: the fidelity set (``--set all``: then the rest of the extended
    set), restricted by ``--only`` and ``--shard K/N`` (every N-th from the K-th: N processes
    with disjoint shards can share the store and the runs folder)."""
    ext = extended_set()
    names = list(FIDELITY_SET)
    if getattr(args, "set", "fidelity") == "all":
        names += [n for n in ext if n not in FIDELITY_SET]
    if args.only:
        unknown = set(args.only) - set(ext)
        if unknown:
            raise SystemExit(f"unknown rewards {sorted(unknown)}")
        names = [n for n in names if n in args.only]
    if getattr(args, "shard", None):
        k, n = (int(v) for v in args.shard.split("/"))
        if not 0 <= k < n:
            raise SystemExit(f"--shard K/N needs 0 <= K < N, got {args.shard}")
        names = names[k::n]
    return {n: ext[n] for n in names}


def _store(args: argparse.Namespace) -> OutcomeStore:
    return OutcomeStore(Path(args.out) / "outcomes")


def _measure(args, cfg, name: str) -> None:
    rs = _rewards(args)
    print(f"{name}: {describe_recipe(cfg)}; seeds {list(cfg.train_seeds)}; recipe "
          f"{recipe_key(cfg)}; {len(rs)} rewards", flush=True)
    measure_per_seed(cfg, rs, _store(args), args.runs, fidelity=name, log=lambda m: print(m, flush=True))


def cmd_truth(args: argparse.Namespace) -> None:
    _measure(args, truth_cfg(load_params(args), args.seeds, workers=args.workers, scale=args.scale,
                             episode_scale=args.episode_scale), "truth")


def cmd_train(args: argparse.Namespace) -> None:
    params = load_params(args)
    names = list(FIDELITIES) if args.fidelity == ["all"] else args.fidelity
    bad = [n for n in names if n not in FIDELITIES]
    if bad:
        raise SystemExit(f"unknown fidelities {bad}; see `list`")
    for n in names:
        _measure(args, fidelity_cfg(params, FIDELITIES[n], workers=args.workers, scale=args.scale,
                                    episode_scale=args.episode_scale), n)


def cmd_list(args: argparse.Namespace) -> None:
    from evonav.report.plan_rates import Rates

    params = load_params(args)
    rates = Rates.load()
    n = len(FIDELITY_SET)
    rows = []
    for name, spec in {**FIDELITIES, "truth": None}.items():
        sc = dict(scale=args.scale, episode_scale=args.episode_scale)
        cfg = truth_cfg(params, **sc) if spec is None else fidelity_cfg(params, spec, **sc)
        k = len(cfg.train_seeds)
        per = k * train_cpu_s(cfg, rates)
        rows.append({"fidelity": name, "recipe": recipe_key(cfg), "seeds": k,
                     "describe": describe_recipe(cfg),
                     "train CPU-s per reward (est.)": round(per),
                     f"x {n} rewards (CPU-h, est.)": round(per * n / 3600, 2)})
    print(pd.DataFrame(rows).to_markdown(index=False))
    print("\nEstimates count training only (evaluation comes on top), at the plan's candidate-reward "
          "rates (evonav/report/plan_rates.csv), and ignore shared trainings (seeds / evaluation "
          "variants of one training are trained once).")


def sweep_table(store: OutcomeStore, params: dict[str, Any], names: list[str], *,
                scale: float = 1.0, episode_scale: float = 1.0, truth_seeds=(0, 1),
                n_resamples: int = 2000, seed: int = 0
                ) -> tuple[pd.DataFrame, Any, dict[str, Any]]:
    """``(table, choice, truth_info)``: one row per fidelity (cost, rho with the truth and its
    interval, n rewards), the choice rule's verdict, and the truth's own coverage and
    seed-to-seed rho."""
    ext = extended_set()
    digests = {n: _digest(ext[n]) for n in names}
    wanted, read = set(digests.values()), {}

    def stored(cfg) -> pd.DataFrame:  # each recipe's rows read once, those of ``names`` only
        key = recipe_key(cfg)
        if key not in read:
            r = store.rows(key)
            read[key] = r[r["digest"].isin(wanted)]
        return read[key]

    tcfg = truth_cfg(params, tuple(truth_seeds), scale=scale, episode_scale=episode_scale)
    trows = stored(tcfg)
    truth = fidelity_rows(trows, tcfg, digests).set_index("reward")
    by_seed = trows.pivot_table(index="digest", columns="seed", values="q").dropna()
    seed_rho = None
    if by_seed.shape[1] >= 2 and len(by_seed) >= 3:
        a, b = by_seed.columns[:2]
        seed_rho = rho_ci(by_seed[a], by_seed[b], n_resamples=n_resamples, seed=seed)
    info = {"truth_recipe": recipe_key(tcfg), "truth": describe_recipe(tcfg),
            "truth_rewards": len(truth), "of": len(names), "truth_seed_rho": seed_rho,
            "truth_seed_noise": seed_noise(trows, tcfg.train_seeds)}
    out, scores = [], []
    base_cfg = fidelity_cfg(params, FIDELITIES[DEFAULT_FIDELITY], scale=scale,
                            episode_scale=episode_scale)
    base = fidelity_rows(stored(base_cfg), base_cfg, digests).set_index("reward")["q"].rename("q_base")
    for name, spec in FIDELITIES.items():
        cfg = fidelity_cfg(params, spec, scale=scale, episode_scale=episode_scale)
        f = fidelity_rows(stored(cfg), cfg, digests).set_index("reward")
        j = f.join(truth[["q"]].rename(columns={"q": "q_truth"}), how="inner")
        rho, lo, hi = (rho_ci(j["q"], j["q_truth"], n_resamples=n_resamples, seed=seed)
                       if len(j) >= 3 else (np.nan, np.nan, np.nan))
        jb = j.join(base, how="inner")
        d = (rho_diff_ci(jb["q"], jb["q_base"], jb["q_truth"], n_resamples=n_resamples, seed=seed)
             if name != DEFAULT_FIDELITY else (np.nan, np.nan, np.nan))
        cpu = float(f["cpu_s"].median()) if len(f) else np.nan  # robust to a process's warm-up
        noise = seed_noise(stored(cfg), cfg.train_seeds)
        out.append({"fidelity": name, "what": spec["what"], "recipe": recipe_key(cfg),
                    "seeds": len(cfg.train_seeds), "H": cfg.human_nums[0], "n": len(j),
                    "CPU-s per reward": round(cpu, 1) if np.isfinite(cpu) else np.nan,
                    "rho": rho, "lo": lo, "hi": hi,
                    "seed_sd": round(noise["sd"], 3) if noise else np.nan,
                    "d_rho": d[0], "d_lo": d[1], "d_hi": d[2],
                    "shares_truth": cfg.stage == tcfg.stage})
        if len(j) >= 3 and cfg.stage != tcfg.stage:  # shared episodes do not compete
            scores.append(FidelityScore(name, cpu, rho, lo, hi, len(j)))
    # only fidelities measured on every reward that has a truth compete (an unfinished run
    # cannot win on a subset)
    return pd.DataFrame(out), choose_fidelity(scores, min_n=max(len(truth), 3)), info


def _noise_line(what: str, noise: dict[str, float] | None) -> str:
    if not noise:
        return f"{what}, sd of q across training seeds: n/a."
    return (f"{what}, sd of q across training seeds on the same episodes, over {noise['n']} "
            f"rewards: {noise['sd']:.3f} (independent episodes alone would give "
            f"{noise['sd_eval']:.3f}).")


def _digest(source: str) -> str:
    from evonav.search.population import source_digest

    return source_digest(source)


def table_dir(out: Path, setting: str) -> Path:
    """Where a setting's table, choice and meta go: ``out`` w/ random, ``out/<setting>`` else.
    ``outcomes.csv`` (every row of the store, both settings) stays in ``out``."""
    return out if setting == "random" else out / setting


def cmd_table(args: argparse.Namespace) -> None:
    params = load_params(args)
    store = _store(args)
    names = list(FIDELITY_SET)
    table, choice, info = sweep_table(store, params, names, scale=args.scale,
                                      episode_scale=args.episode_scale,
                                      truth_seeds=args.truth_seeds,
                                      n_resamples=args.bootstrap, seed=args.seed)
    t = table.copy()
    t["rho [95% CI]"] = [f"{r:.2f} [{lo:.2f}, {hi:.2f}]" if np.isfinite(r) else "n/a"
                         for r, lo, hi in zip(t["rho"], t["lo"], t["hi"])]
    vs = f"rho - rho({DEFAULT_FIDELITY}) [95% CI]"
    t[vs] = [f"{r:+.2f} [{lo:+.2f}, {hi:+.2f}]" if np.isfinite(lo) else "n/a"
             for r, lo, hi in zip(t["d_rho"], t["d_lo"], t["d_hi"])]
    sr = info["truth_seed_rho"]
    text = [f"# Fidelity sweep: Spearman of each fidelity's q with the ground truth", "",
            f"Setting: `{args.setting}` (every fidelity and the truth are trained and evaluated "
            f"in it).", "",
            f"Ground truth: {info['truth']} (recipe {info['truth_recipe']}), seeds "
            f"{' and '.join(map(str, args.truth_seeds))}; truth "
            f"q = SR - CR at H = {truth_cfg(params).human_nums[0]}, mean of the seeds; measured for "
            f"{info['truth_rewards']} of the {info['of']} rewards of the fidelity set. A "
            f"fidelity's q: SR - CR at its own evaluated H, mean over its seeds. rho: Spearman over "
            f"the rewards measured at both (n); 95 % CI: seeded percentile bootstrap over rewards "
            f"({args.bootstrap} resamples, seed {args.seed}). CPU-s per reward: measured, training of "
            f"all its seeds + its evaluation, median over the rewards (the first evaluation of a "
            f"process also pays its warm-up); a training shared by several fidelities counts in "
            f"full for each.",
            "", (f"Truth, first seed vs second: rho {sr[0]:.2f} [{sr[1]:.2f}, {sr[2]:.2f}] (a "
                 f"ceiling on what any fidelity can reach)." if sr
                 else "Truth, first seed vs second: n/a."), "",
            _noise_line("Truth", info["truth_seed_noise"]), "",
            t[["fidelity", "what", "seeds", "H", "n", "CPU-s per reward", "rho [95% CI]",
               vs, "seed_sd", "shares_truth", "recipe"]].to_markdown(index=False), "",
            f"{vs}: the difference from the Stage II default's rho over the same rewards, with "
            f"a paired bootstrap interval (the rewards resampled once for both).", "",
            "seed_sd: at a fidelity with several seeds, the sd of q across its seeds on the same "
            "episodes, pooled over rewards (what `keep_seed_sd` stands for).", "",
            "shares_truth: the fidelity is evaluated on the truth's manifest (stage3, its first "
            "episodes), so both share the scenario draw and its noise, which lifts rho; these rows "
            "do not compete in the choice (the `_m2` rows are the same trainings on the stage2 "
            "manifest).", "",
            f"**Choice** (among fidelities not sharing the truth's episodes, the cheapest with "
            f"rho lower bound > 0 and rho >= 0.6): "
            f"{'' if choice.qualifies else 'NONE QUALIFIES; '}{choice.reason}", ""]
    print("\n".join(text))
    out = Path(args.out)
    tables = table_dir(out, args.setting)
    tables.mkdir(parents=True, exist_ok=True)
    (Path(args.md) if args.md else tables / "table.md").write_text("\n".join(text))
    table.to_csv(tables / "table.csv", index=False)
    ext = extended_set()
    names_of = {_digest(s): n for n, s in ext.items()}
    rows = store.rows()
    rows["reward"] = [names_of.get(d, r) for d, r in zip(rows["digest"], rows["reward"])]
    rows.to_csv(out / "outcomes.csv", index=False)
    (tables / "meta.json").write_text(json.dumps(
        {"reward_set_digest": set_digest(ext), "fidelity_set": names, "recipes": store.recipes(),
         "choice": dataclasses.asdict(choice)}, indent=1))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(RESULTS), help="results (small files, committed)")
    ap.add_argument("--runs", default="runs/fidelity_sweep", help="trainings and models")
    ap.add_argument("--preset", default="laptop")
    ap.add_argument("--setting", default="random")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--scale", type=float, default=1.0, help="multiply every K (proof runs)")
    ap.add_argument("--episode-scale", type=float, default=1.0,
                    help="multiply every E (proof runs)")
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("list")
    a = sub.add_parser("truth")
    a.add_argument("--set", choices=("fidelity", "all"), default="fidelity")
    a.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    a.add_argument("--only", nargs="+", default=None, help="only these rewards")
    a.add_argument("--shard", default=None, help="K/N: every N-th reward from the K-th")
    b = sub.add_parser("train")
    b.add_argument("--fidelity", nargs="+", required=True, help="names of FIDELITIES, or all")
    b.add_argument("--set", choices=("fidelity", "all"), default="fidelity")
    b.add_argument("--only", nargs="+", default=None, help="only these rewards")
    b.add_argument("--shard", default=None, help="K/N: every N-th reward from the K-th")
    c = sub.add_parser("table")
    c.add_argument("--md", default=None)
    c.add_argument("--bootstrap", type=int, default=2000)
    c.add_argument("--truth-seeds", type=int, nargs="+", default=[0, 1])
    c.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    {"list": cmd_list, "truth": cmd_truth, "train": cmd_train, "table": cmd_table}[args.cmd](args)


if __name__ == "__main__":
    main()
