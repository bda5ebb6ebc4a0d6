"""Stage ``behaviour``: trained CrowdNav++ and EvoNav policies and the classical ones (ORCA, SF)
on the same held-out ``test`` scenarios, drawn side by side (the paper's ``fig:visualization``).

Inputs (nothing is trained here):

* learned policies: the final-evaluation protocol's run folders, named by
  ``out/baselines_learned/tidy.csv`` (CrowdNav++) and ``out/final_evonav/<setting>/tidy.csv``
  (EvoNav): the row of ``behaviour.train_seed`` in ``behaviour.setting`` gives ``run_folder``
  (``model.zip``, loaded with the project's safe loader through
  :func:`evonav.rl.evaluate.load_policy`) and ``episodes.csv`` (the recorded held-out outcomes);
* classical policies: evaluated here (deterministic, seconds).

Steps: (1) scan: each policy's outcome on the first ``scan`` seeds of the ``test`` manifest at
H = ``behaviour.human_num`` (learned: read from the recorded ``episodes.csv`` when it holds that
H, else evaluated); (2) choose scenarios by :func:`evonav.report.behaviour.select_scenarios`;
(3) re-run every policy on the chosen seeds keeping the episodes, checking each outcome against
the scan (``reproduced``); (4) write ``behaviour.csv`` (one row per chosen scenario x policy:
outcome, time, path length, min distance, why chosen, source), ``behaviour_scan.csv``,
``behaviour.md``, ``behaviour.tex``, ``behaviour.png``/``.pdf`` (panels), ``gifs/``,
``metrics.json``, ``run.json``.

A policy whose input is missing (stage not run, no row for the seed, failed training, no model)
is reported missing with the reason; the others are still scanned and drawn.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import pandas as pd

from evonav.report import behaviour as bh
from evonav.runrecord import start_run, write_json

STAGE = "behaviour"
#: Where each learned policy's protocol rows are (``{setting}`` filled in).
TIDY = {"crowdnav": "out/baselines_learned/tidy.csv", "dsrnn": "out/baselines_learned/tidy.csv",
        "evonav": "out/final_evonav/{setting}/tidy.csv",
        "eureka": "out/final_eureka/{setting}/tidy.csv", "card": "out/final_card/{setting}/tidy.csv"}
CLASSICAL = {"orca": "ORCA", "social_force": "SF"}
#: Display names (a learned policy's tidy ``label`` wins).
LABELS = {"crowdnav": "CrowdNav++", "dsrnn": "DS-RNN", "evonav": "EvoNav", "eureka": "Eureka",
          "card": "CARD", **CLASSICAL}
#: Animation settings (as baselines_classical): every 2nd state at 4 frames/s.
GIF_STRIDE, GIF_FPS, GIF_DPI = 2, 4, 70
#: A scan evaluated here keeps its episodes (for drawing without a re-run) up to this many
#: scenarios (~0.7 MB each at H = 20); a larger scan re-runs the chosen seeds.
KEEP_SCAN_RECORDS = 200


@dataclass(frozen=True)
class BehaviourConfig:
    """The stage's typed config (built once by :func:`config_from_params`).

    setting: simulator setting; human_num: H of the scan and drawings; train_seed: which
    training seed's model of each learned policy; scan: how many ``test`` seeds are scanned;
    compare: the two policy keys whose differing outcomes choose scenarios; policies: every
    policy drawn (learned keys of :data:`TIDY`, classical keys of :data:`CLASSICAL`);
    differing / random: k and r of the selection rule; rng_seed: its random draw; gifs: how
    many of the chosen scenarios (in order) get a GIF per policy; sim: SimConfig overrides.
    """

    setting: str
    human_num: int
    train_seed: int
    scan: int
    compare: tuple[str, str]
    policies: tuple[str, ...]
    differing: int
    random: int
    rng_seed: int
    gifs: int
    sim: Mapping[str, Any]
    preset: str

    def __post_init__(self) -> None:
        unknown = [p for p in self.policies if p not in TIDY and p not in CLASSICAL]
        if unknown:
            raise ValueError(f"behaviour.policies: unknown {unknown}; known "
                             f"{sorted(TIDY) + sorted(CLASSICAL)}")
        if len(self.compare) != 2 or not set(self.compare) <= set(self.policies):
            raise ValueError(f"behaviour.compare must name two of behaviour.policies, got "
                             f"{list(self.compare)}")
        if self.scan < 1 or self.differing < 0 or self.random < 0 or self.gifs < 0:
            raise ValueError("behaviour: scan >= 1 and differing, random, gifs >= 0 required")


def config_from_params(params: Mapping[str, Any]) -> BehaviourConfig:
    """``behaviour`` group; null entries: setting = first of ``settings``, human_num =
    ``table_main.human_num``, train_seed = first of ``final_eval.train_seeds``, scan = the
    final evaluation's E (``final_eval.episodes``, else ``eval.episodes``)."""
    b = dict(params.get(STAGE) or {})
    fe = dict(params.get("final_eval") or {})
    ev = dict(params.get("eval") or {})
    setting = b.get("setting") or (params.get("settings") or ["random"])[0]
    h = b.get("human_num") or (params.get("table_main") or {}).get("human_num") or ev.get("human_num", 20)
    seed = b.get("train_seed")
    if seed is None:
        seed = (fe.get("train_seeds") or [0])[0]
    scan = b.get("scan") or fe.get("episodes") or ev.get("episodes", 100)
    pols = tuple(b.get("policies") or ("crowdnav", "evonav", "orca", "social_force"))
    return BehaviourConfig(
        setting=str(setting), human_num=int(h), train_seed=int(seed), scan=int(scan),
        compare=tuple(b.get("compare") or ("crowdnav", "evonav")), policies=pols,
        differing=int(b.get("differing", 3)), random=int(b.get("random", 2)),
        rng_seed=int(b.get("seed", 0)), gifs=int(b.get("gifs", 1)),
        sim={**dict(params.get("sim") or {}), "setting": str(setting)},
        preset=str(params.get("preset", "?")))


@dataclass
class _Learned:
    key: str
    label: str
    policy: str  # policy preset
    folder: Path
    tidy: Path


def find_learned(cfg: BehaviourConfig, key: str, root: Path) -> _Learned | str:
    """The run folder of ``key``'s model at ``cfg.train_seed``, or the reason it is missing."""
    tidy = root / TIDY[key].format(setting=cfg.setting)
    if not tidy.is_file():
        return f"no {TIDY[key].format(setting=cfg.setting)} (its final-evaluation stage has not run)"
    t = pd.read_csv(tidy)
    rows = t[(t["method"] == key) & (t["setting"] == cfg.setting)]
    if not len(rows):
        return f"{tidy.relative_to(root)} has no {key} run in setting {cfg.setting}"
    r = rows[rows["train_seed"] == cfg.train_seed]
    if not len(r):
        return (f"{tidy.relative_to(root)}: no {key} run with training seed {cfg.train_seed} "
                f"(have {sorted(set(rows['train_seed'].astype(int)))})")
    r = r.iloc[0]
    if not bool(r["ok"]):
        return f"the {key} training with seed {cfg.train_seed} failed (run {r['run_key']})"
    folder = Path(str(r["run_folder"]))
    folder = folder if folder.is_absolute() else root / folder
    if not (folder / "model.zip").is_file():
        return f"no model.zip in {folder}"
    return _Learned(key, str(r["label"]), str(r["policy"]), folder, tidy)


def _sim_config(cfg: BehaviourConfig) -> Any:
    from evonav.sim.config import SimConfig

    c = SimConfig.from_dict(dict(cfg.sim))
    if cfg.human_num > c.max_human_num:
        raise ValueError(f"behaviour.human_num {cfg.human_num} > sim.max_human_num {c.max_human_num}")
    return c.replace(human_num=cfg.human_num)


def _robot_policy(key: str, learned: _Learned | None) -> Any:
    if learned is not None:
        from evonav.rl.evaluate import load_policy

        return load_policy(learned.folder / "model.zip", learned.policy, name=key)
    from evonav.sim.policies import make_policy

    return make_policy(key)


def _evaluate(policy: Any, seeds: list[int], sim: Any, key: str, keep: bool) -> Any:
    from evonav.sim.evaluate import evaluate_episodes

    return evaluate_episodes(policy, seeds, sim, policy_name=key, keep_records=keep)


def run(params: dict[str, Any], outdir: str | os.PathLike, root: str | os.PathLike = "."
        ) -> dict[str, Any]:
    """Run the stage (see the module docstring); returns ``files``, ``metrics``, ``table`` (the
    wide display table), ``missing``."""
    from evonav.sim.manifest import make_manifest
    from evonav.sim.render import animate

    cfg = config_from_params(params)  # typed config, built once here
    root, outdir = Path(root), Path(outdir)
    with start_run(outdir, stage=STAGE, params=params) as r:
        sim = _sim_config(cfg)
        seeds = list(make_manifest("test", cfg.scan).seeds)
        r.seeds["manifest"] = {"purpose": "test", "n": cfg.scan, "H": cfg.human_num}
        labels: dict[str, str] = dict(LABELS)
        missing: dict[str, str] = {}
        learned: dict[str, _Learned] = {}
        for p in cfg.policies:
            if p in TIDY:
                got = find_learned(cfg, p, root)
                if isinstance(got, str):
                    missing[p] = got
                    r.log("policy %s missing: %s", p, got)
                else:
                    learned[p] = got
                    labels[p] = got.label
        # (1) scan
        scans, sources, pols = [], {}, {}
        kept: dict[str, dict[int, Any]] = {}  # scans evaluated here: their episodes, by seed
        for p in cfg.policies:
            if p in missing:
                continue
            lr = learned.get(p)
            try:
                pols[p] = _robot_policy(p, lr)
            except Exception as e:  # an unreadable model is a missing input, not a crash
                missing[p] = f"could not load {lr.folder / 'model.zip'}: {type(e).__name__}: {e}"
                r.log("policy %s missing: %s", p, missing[p])
                continue
            rec = _recorded_scan(lr, cfg, seeds) if lr is not None else None
            if rec is not None:
                src = f"{(lr.folder / 'episodes.csv').relative_to(root)} (recorded held-out evaluation)"
                df = rec
            else:
                ev = _evaluate(pols[p], seeds, sim, p, keep=cfg.scan <= KEEP_SCAN_RECORDS)
                df = ev.episodes
                kept[p] = {int(x.seed): x for x in ev.records}
                src = ("evaluated here: " + (f"{(lr.folder / 'model.zip').relative_to(root)}"
                                             if lr is not None else f"classical policy {p}"))
            df = df.assign(policy=p, source=src)
            sources[p] = src
            scans.append(df[list(bh.SCAN_COLUMNS)])
            r.log("scan %s: %d scenarios from %s", p, len(df), src)
        scan = (pd.concat(scans, ignore_index=True) if scans
                else pd.DataFrame(columns=list(bh.SCAN_COLUMNS)))
        # (2) choose
        a, b = cfg.compare
        chosen = bh.select_scenarios(scan, seeds, a, b, differing=cfg.differing,
                                     random=cfg.random, seed=cfg.rng_seed, labels=labels)
        r.log("chosen scenarios: %s", chosen[["seed", "kind"]].to_dict(orient="records"))
        # (3) re-run the chosen seeds with records
        records, eps = {}, []
        cseeds = [int(s) for s in chosen["seed"]]
        gif_seeds = set(cseeds[:cfg.gifs])
        gifs: list[str] = []
        for p, pol in pols.items():
            if not cseeds:
                break
            if p in kept and all(s in kept[p] for s in cseeds):  # deterministic: no re-run
                recs = [kept[p][s] for s in cseeds]
                eps.append(scan[scan["policy"] == p].set_index("seed").loc[cseeds].reset_index())
            else:
                ev = _evaluate(pol, cseeds, sim, p, keep=True)
                eps.append(ev.episodes.assign(policy=p))
                recs = ev.records
            for rec in recs:
                records[(int(rec.seed), p)] = rec
                if int(rec.seed) in gif_seeds:
                    rec.policy = labels.get(p, p)
                    gifs += [str(x) for x in animate(rec, outdir / "gifs" / f"{p}_seed{rec.seed}.gif",
                                                     fps=GIF_FPS, stride=GIF_STRIDE, dpi=GIF_DPI,
                                                     mp4=False)]
        episodes = pd.concat(eps, ignore_index=True) if eps else pd.DataFrame(
            columns=["seed", "policy", "outcome", "time_s", "path_length_m", "min_dist_m", "itr_pct"])
        context = {"setting": cfg.setting, "H": cfg.human_num, "train_seed": cfg.train_seed}
        table = bh.chosen_table(chosen, episodes, scan, cfg.policies, labels, missing, context,
                                {**sources, **{p: f"{sources[p]}; model "
                                                  f"{(learned[p].folder / 'model.zip').relative_to(root)}"
                                               for p in learned if p in sources}},
                                learned=list(learned))
        metrics = bh.scan_metrics(scan, seeds, a, b, labels)
        ok = table[table["status"] == "ok"]
        rep = ok["reproduced"].dropna()
        metrics.update({"chosen": len(chosen), "chosen_differing": int((chosen["kind"] == "differ").sum()),
                        "reproduced_fraction": round(float(rep.astype(bool).mean()), 4) if len(rep) else None,
                        "H": cfg.human_num, "setting": cfg.setting, "train_seed": cfg.train_seed,
                        "missing": sorted(missing)})
        # (4) write
        files = {"csv": outdir / "behaviour.csv", "scan": outdir / "behaviour_scan.csv",
                 "md": outdir / "behaviour.md", "tex": outdir / "behaviour.tex",
                 "figure": outdir / "behaviour.png", "metrics": outdir / "metrics.json"}
        table.to_csv(files["csv"], index=False)
        scan.to_csv(files["scan"], index=False)
        head = (f"Behaviour comparison ({cfg.preset} preset): {len(chosen)} held-out `test` "
                f"scenarios of the first {cfg.scan} (setting {cfg.setting}, H = {cfg.human_num}, "
                f"learned models of training seed {cfg.train_seed}); chosen by rule: the first "
                f"{cfg.differing} where {labels.get(a, a)} and {labels.get(b, b)} outcomes differ, "
                f"then {cfg.random} seeded-random (seed {cfg.rng_seed}) from the rest. "
                f"Cells: outcome, episode time, path length, min robot-human distance.")
        files["md"].write_text(bh.to_markdown(table, metrics, missing, head))
        files["tex"].write_text(bh.to_latex(table))
        bh.plot_panels(records, chosen, cfg.policies, labels, missing, files["figure"],
                       title=f"Behaviour on held-out scenarios ({cfg.preset}, {cfg.setting}, "
                             f"H={cfg.human_num})", table=table)
        write_json(files["metrics"], metrics)
        r.extra.update({"missing": missing, "gifs": [str(Path(g).relative_to(outdir)) for g in gifs],
                        "chosen": chosen.to_dict(orient="records")})
    return {"files": {k: str(v) for k, v in files.items()}, "metrics": metrics,
            "table": bh.wide(table), "missing": missing, "gifs": gifs}


def _recorded_scan(lr: _Learned, cfg: BehaviourConfig, seeds: list[int]) -> pd.DataFrame | None:
    """The recorded held-out episodes of this run at H on exactly ``seeds`` (None when the
    recording does not cover them)."""
    f = lr.folder / "episodes.csv"
    if not f.is_file():
        return None
    e = pd.read_csv(f)
    e = e[(e["H"] == cfg.human_num) & (e["setting"] == cfg.setting) & e["seed"].isin(seeds)]
    if sorted(e["seed"].astype(int)) != sorted(seeds):
        return None
    return e.set_index("seed").loc[seeds].reset_index()
