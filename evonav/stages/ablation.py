"""Stage ``ablation``: the paper's Table 2 in one setting (DVC ``foreach``). The best reward after
each stage -- R1[0] (``out/stage1/<s>/population.json``), R2[0] (``out/stage2/<s>/population.json``),
R3[0] (``out/stage3/<s>/best/reward.py``) -- and CrowdNav++'s reward are retrained with fresh seeds
and evaluated on the held-out ``test`` manifest by the final-evaluation protocol
(:mod:`evonav.rl.protocol`, same ``final_eval`` recipe and cache as ``final_evonav`` /
``baselines_learned``).

CrowdNav++ and EvoNav (Full) are the ``crowdnav`` and ``evonav`` entries of ``final_eval.methods``
themselves, so their runs are cache hits when ``baselines_learned`` / ``final_evonav`` trained
them (a run key is the reward digest, policy, recipe, setting, seed, evaluation and code digest;
the method's name is not in it). R1[0] and R2[0] are written to ``rewards/stage1_best.py`` and
``rewards/stage1_2_best.py`` in the output folder and run with the ``evonav`` entry's policy and
budget. Params ``ablation``: ``human_num`` (H of the table), ``rows`` (which rows),
``paper_values``. Outputs: ``ablation.csv`` (long, with run keys), ``ablation.md``, ``ablation.tex``,
``ablation.png``/``.pdf``, ``tidy.csv``, ``summary.csv``, ``runs/``, ``metrics.json``."""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

import pandas as pd

from evonav.report import ablation as ab
from evonav.report.budget_labels import stated_final_budget
from evonav.rl.protocol import (
    Method, config_from_params, methods_from_params, run_protocol, summarize_protocol,
)
from evonav.runrecord import start_run, write_json
from evonav.stages._common import with_setting

#: Method keys of the two rows this stage adds (the others are final_eval.methods entries).
STAGE_KEYS = {"stage1": "evonav_stage1", "stage1_2": "evonav_stage12"}


def best_of_population(path: Path) -> dict[str, Any]:
    """The first (best) candidate of a search stage's ``population.json``."""
    d = json.loads(Path(path).read_text())
    cands = d.get("candidates") or []
    if not cands:
        raise ValueError(f"{path} holds no measured candidate")
    return cands[0]


def ablation_methods(params: dict[str, Any], outdir: Path, setting: str, rows: list[str]
                     ) -> tuple[dict[str, Method], dict[str, str], dict[str, Any]]:
    """``({row: Method}, {row: reason it is missing}, {row: provenance})`` for ``setting``."""
    evonav = methods_from_params(params, ["evonav"])[0]
    methods: dict[str, Method] = {}
    missing: dict[str, str] = {}
    prov: dict[str, Any] = {}
    for row in rows:
        if row not in ab.ROWS:
            raise ValueError(f"ablation.rows: unknown row {row!r}; known: {list(ab.ROWS)}")
        if row == "crowdnav":
            methods[row] = methods_from_params(params, ["crowdnav"])[0]
        elif row == "full":
            m = evonav
            path = Path(m.reward[5:].format(setting=setting))
            if path.is_file():
                methods[row] = m
                meta = path.with_name("meta.json")
                prov[row] = {"file": str(path), **(json.loads(meta.read_text()) if meta.is_file() else {})}
            else:
                missing[row] = f"no {path} (run stage3)"
        else:
            # R1 is what Stage II reads (stage2.input), R2 what Stage III reads (stage3.input)
            stage = "stage1" if row == "stage1" else "stage2"
            pop = Path(params["stage2" if row == "stage1" else "stage3"]["input"])
            if not pop.is_file():
                missing[row] = f"no {pop} (run {stage})"
                continue
            best = best_of_population(pop)
            f = outdir / "rewards" / f"{row}_best.py"
            f.parent.mkdir(parents=True, exist_ok=True)
            f.write_text(best["source"])
            prov[row] = {"file": str(f), "from": str(pop), "id": best["id"],
                         "digest": best.get("digest"), "score1": best.get("score"),
                         "metrics": best.get("metrics")}
            methods[row] = dataclasses.replace(evonav, key=STAGE_KEYS[row], label=ab.ROWS[row],
                                               reward=f"file:{f}")
    return methods, missing, prov


#: Rows whose run is made by a stage that runs every setting in one call (``baselines_learned``:
#: its ``sim`` params carry no ``setting``); the others follow the per-setting stages
#: (``final_evonav``: ``sim.setting`` filled in). The simulated config is the same either way (the
#: protocol sets the row's setting), but ``sim`` is part of the run key, so each row is planned
#: like the stage it shares its runs with.
ALL_SETTINGS_ROWS = ("crowdnav",)


def _run_rows(cfgs: dict[str, Any], methods: dict[str, Method], setting: str, outdir: Path,
              log: Any) -> pd.DataFrame:
    """Run the protocol once per distinct run (rows whose config, reward code, policy and budget
    agree, e.g. R1[0] == R3[0] or R2[0] == R3[0] when a stage kept the code, share their runs: one
    training, not two writing one cache folder), then give every row its copy, tagged ``row``.
    ``cfgs``: the ProtocolConfig of each row."""
    reps: dict[tuple, tuple[Any, Method]] = {}
    group: dict[str, tuple] = {}
    # final_eval's own entries first: a row sharing their runs names them in ``shared_with``
    for row, m in sorted(methods.items(), key=lambda kv: kv[0] not in ("crowdnav", "full")):
        cfg = cfgs[row]
        g = (id(cfg), m.reward_for(setting)[1], m.policy, cfg.steps_for(m))
        group[row] = g
        reps.setdefault(g, (cfg, m))
    by_cfg: dict[int, tuple[Any, list[Method]]] = {}
    for cfg, m in reps.values():
        by_cfg.setdefault(id(cfg), (cfg, []))[1].append(m)
    frames = [run_protocol(cfg, ms, [setting], outdir, log=log) for cfg, ms in by_cfg.values()]
    if not frames:
        return pd.DataFrame()
    tidy = pd.concat(frames, ignore_index=True)
    parts = []
    for row, m in methods.items():
        rep = reps[group[row]][1]
        part = tidy[tidy["method"] == rep.key].copy()
        part["shared_with"] = "" if rep is m else rep.key
        part["method"], part["label"], part["reward"] = m.key, ab.ROWS[row], m.reward
        part.insert(0, "row", row)
        parts.append(part)
    return pd.concat(parts, ignore_index=True)


def run(params: dict[str, Any], outdir: str | os.PathLike, setting: str | None = None
        ) -> dict[str, Any]:
    base_cfg = config_from_params(params)  # as baselines_learned builds it (sim without setting)
    params = with_setting(params, setting)
    setting = params["setting"]
    a = params.get("ablation") or {}
    human_num = int(a.get("human_num", 20))
    rows = list(a.get("rows") or ab.ROWS)
    paper_path = Path(a.get("paper_values") or ab.PAPER_VALUES)
    if not paper_path.is_file():  # run from another folder: the packaged copy
        paper_path = ab.PAPER_VALUES
    cfg = config_from_params(params)  # typed config, built once here (the final_eval recipe)
    if human_num not in cfg.human_nums:
        raise ValueError(f"ablation.human_num {human_num} is not evaluated by the protocol "
                         f"(final_eval.human_nums = {list(cfg.human_nums)})")
    outdir = Path(outdir)
    with start_run(outdir, stage="ablation", params=params) as r:
        methods, missing, prov = ablation_methods(params, outdir, setting, rows)
        r.seeds.update({"train": list(cfg.train_seeds), "manifest": {"purpose": "test", "n": cfg.episodes}})
        for row, why in missing.items():
            r.log("row %s missing: %s", row, why)
        cfgs = {row: base_cfg if row in ALL_SETTINGS_ROWS else cfg for row in methods}
        tidy = _run_rows(cfgs, methods, setting, outdir, r.log)
        if len(tidy):
            tidy.to_csv(outdir / "tidy.csv", index=False)
            summarize_protocol(tidy).to_csv(outdir / "summary.csv", index=False)
        long = ab.build_long(tidy, ab.load_paper_values(paper_path), human_num, [setting], rows,
                             {(setting, k): v for k, v in missing.items()},
                             source=str(outdir / "tidy.csv"),
                             final_steps=stated_final_budget(params))
        files = {"csv": outdir / "ablation.csv", "md": outdir / "ablation.md",
                 "tex": outdir / "ablation.tex", "figure": outdir / "ablation.png",
                 "metrics": outdir / "metrics.json"}
        long.to_csv(files["csv"], index=False)
        wide = ab.wide_text(long)
        files["md"].write_text(ab.to_markdown(
            wide, human_num, ab.budget_text(long, stated_final_budget(params))))
        files["tex"].write_text(ab.to_latex(long, human_num))
        ab.plot_bars(long, files["figure"])
        write_json(outdir / "rewards.json", prov)
        metrics = ab.headline(long)
        metrics["train_wall_s"] = float(tidy.drop_duplicates("run_key")["train_wall_s"].sum()) if len(tidy) else 0.0
        write_json(files["metrics"], metrics)
        r.extra["metrics"] = metrics
    return {"files": {k: str(v) for k, v in files.items()}, "metrics": metrics, "table": wide,
            "rewards": prov}


__all__ = ["run", "ablation_methods", "best_of_population", "STAGE_KEYS", "ALL_SETTINGS_ROWS"]
