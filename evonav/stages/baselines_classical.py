"""Stage ``baselines_classical``: the SF and ORCA rows of the paper's main table.

Evaluates the classical robot policies (Social Force, ORCA) in both settings (``random``,
``no_random``) on the first ``E`` seeds of the ``test`` manifest, with CrowdNav++'s test protocol
(ground-truth futures for ITR/SD), and writes to ``outdir``:

* ``episodes.csv`` -- tidy table, one row per (setting, policy, seed);
* ``summary.csv`` -- one row per (setting, policy, H): metrics and their std, counts;
* ``summary.md`` -- the same as ``mean ± std`` text (SR/CR/TR in percent);
* ``metrics.json`` -- flat ``<policy>.<setting>.<metric>`` keys for ``dvc metrics show``;
* ``manifest.json`` -- the seeds used;
* ``gifs/<policy>_<setting>_seed<seed>.gif`` -- the first ``gifs`` episodes of each
  (policy, setting), same scenarios for every policy (``orca_frozen`` has none), plus a PNG of
  their last frame;
* ``run.json`` / ``log.txt`` -- the run record.

Params read: ``eval.episodes`` (E), ``eval.human_num`` (H), ``baselines_classical.gifs``,
``baselines_classical.settings`` (default both), ``baselines_classical.policies`` (default
``[orca, orca_frozen, social_force]``; ``orca_frozen`` is ORCA with CrowdNav++'s frozen robot-ORCA
radii, ``SimConfig.robot_orca_frozen_radii``, so the stage reports ORCA both ways, and
``metrics.json`` gets ``orca_frozen.<setting>.agreement_with_orca``, the share of episodes whose
outcome is the same both ways), ``baselines_classical.batch_size`` (default 16),
``baselines_classical.crowdnav_compat`` (default false: CrowdNav++'s path length with the reset
jump and NT = time limit without successes), ``sim`` (overrides
for :meth:`SimConfig.from_dict` on top of the setting preset; ``eval.human_num`` wins over
``sim.human_num``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import pandas as pd

from evonav import progress
from evonav.runrecord import start_run, write_json
from evonav.sim.config import SETTINGS
from evonav.sim.manifest import make_manifest
from evonav.sim.metrics import flat_metrics, format_summary, summarize
from evonav.sim.record import EpisodeRecord
from evonav.sim.rollout import DEFAULT_BATCH_SIZE

STAGE = "baselines_classical"
DEFAULT_SETTINGS = SETTINGS
DEFAULT_POLICIES = ("orca", "orca_frozen", "social_force")
#: Animation settings: every GIF_STRIDE-th state at GIF_FPS frames/s (2x real time at dt 0.25).
GIF_STRIDE, GIF_FPS, GIF_DPI = 2, 4, 70
#: Policies without animations (a comparison row, not a row of the paper's table).
NO_GIFS = ("orca_frozen",)
#: Row labels used in the paper's table.
PAPER_NAMES = {"orca": "ORCA", "orca_frozen": "ORCA (CrowdNav++ frozen radii)", "social_force": "SF"}


def _get(params: Mapping[str, Any], group: str, key: str, default: Any = ...) -> Any:
    g = params.get(group)
    if g is None or key not in g:
        if default is ...:
            raise KeyError(f"params: missing {group}.{key}")
        return default
    return g[key]


def sim_config_for(setting: str, params: Mapping[str, Any]):
    """The SimConfig of one setting: preset, then ``params["sim"]``, then ``eval.human_num``
    (``max_human_num`` raised to H when needed)."""
    from evonav.sim.config import SimConfig

    d = dict(params.get("sim") or {})
    if "setting" in d and d["setting"] != setting:
        d.pop("setting")  # the stage iterates over settings itself
    d["setting"] = setting
    h = int(_get(params, "eval", "human_num", d.get("human_num", 20)))
    d["human_num"] = h
    d["max_human_num"] = max(int(d.get("max_human_num", h)), h)
    return SimConfig.from_dict(d)


def make_policy(name: str) -> Any:
    """A classical robot policy by name (``orca`` or ``social_force``)."""
    from evonav.sim.policies import make_policy as _make

    return _make(name)


def run(params: dict, outdir: str) -> dict:
    """Evaluate the classical baselines and write the stage's artifacts (see module docstring).

    Returns:
        JSON-able dict: ``outdir``, ``files`` (name -> path), ``metrics`` (the flat dict written
        to metrics.json), ``summary`` (list of row dicts of summary.csv), ``gifs`` (paths).
    """
    from evonav.sim.evaluate import evaluate_episodes
    from evonav.sim.render import animate, save_frame

    n_ep = int(_get(params, "eval", "episodes"))
    n_gif = int(_get(params, STAGE, "gifs", 0))
    settings = list(_get(params, STAGE, "settings", DEFAULT_SETTINGS))
    policy_names = list(_get(params, STAGE, "policies", DEFAULT_POLICIES))
    batch_size = int(_get(params, STAGE, "batch_size", DEFAULT_BATCH_SIZE))
    compat = bool(_get(params, STAGE, "crowdnav_compat", False))
    if n_ep < 1:
        raise ValueError(f"eval.episodes must be >= 1, got {n_ep}")
    if not 0 <= n_gif <= n_ep:
        raise ValueError(f"{STAGE}.gifs must be in [0, eval.episodes], got {n_gif}")
    unknown = sorted(set(policy_names) - set(PAPER_NAMES))
    if unknown:
        raise ValueError(f"{STAGE}.policies: unknown {unknown}; known {sorted(PAPER_NAMES)}")
    configs = {s: sim_config_for(s, params) for s in settings}  # validate all before running
    manifest = make_manifest("test", n_ep)

    with start_run(outdir, stage=STAGE, params=params) as run:
        out = run.outdir
        manifest.save(out / "manifest.json")
        run.seeds["manifest"] = {"purpose": manifest.purpose, "n": len(manifest),
                                 "first": manifest.seeds[0], "last": manifest.seeds[-1]}
        tables, gifs = [], []
        gif_seeds = set(manifest.seeds[:n_gif])
        n_runs = len(settings) * len(policy_names)
        for setting in settings:
            for name in policy_names:
                cfg = configs[setting]
                progress.update(STAGE, "run", len(tables), n_runs,
                                note=f"{name} in {setting}: {n_ep} episodes")
                run.log("evaluating %s in %s: %d episodes, H=%d", name, setting, n_ep,
                        cfg.human_num)

                def keep(rec: EpisodeRecord, _n=name, _s=setting) -> None:
                    if rec.seed in gif_seeds and _n not in NO_GIFS:
                        base = out / "gifs" / f"{_n}_{_s}_seed{rec.seed}"
                        base.parent.mkdir(parents=True, exist_ok=True)
                        gifs.extend(str(p) for p in animate(
                            rec, base.with_suffix(".gif"), fps=GIF_FPS, stride=GIF_STRIDE,
                            dpi=GIF_DPI))
                        save_frame(rec, -1, base.with_suffix(".png"), dpi=80)

                ev = evaluate_episodes(make_policy(name), manifest, cfg, policy_name=name,
                                       batch_size=batch_size, on_record=keep,
                                       crowdnav_compat=compat)
                tables.append(ev.episodes)
                s = ev.summary.iloc[0]
                run.log("%s/%s: SR %.3f CR %.3f TR %.3f", name, setting, s["SR"], s["CR"],
                        s["TR"])
        progress.update(STAGE, "run", n_runs, n_runs, note="writing tables")
        episodes = pd.concat(tables, ignore_index=True)
        summary = summarize(episodes, crowdnav_compat=compat)
        metrics = flat_metrics(summary)
        metrics.update(frozen_agreement(episodes))
        files = {
            "episodes": out / "episodes.csv",
            "summary": out / "summary.csv",
            "summary_md": out / "summary.md",
            "metrics": out / "metrics.json",
            "manifest": out / "manifest.json",
        }
        episodes.to_csv(files["episodes"], index=False)
        summary.to_csv(files["summary"], index=False)
        files["summary_md"].write_text(_markdown(format_summary(summary)))
        write_json(files["metrics"], metrics)
        run.extra["gifs"] = [str(Path(g).relative_to(out)) for g in gifs]
    return {"outdir": str(out), "files": {k: str(v) for k, v in files.items()},
            "metrics": metrics, "summary": summary.to_dict(orient="records"), "gifs": gifs}


def frozen_agreement(episodes: pd.DataFrame) -> dict[str, float]:
    """``orca_frozen.<setting>.agreement_with_orca``: share of seeds with the same outcome for
    ``orca`` and ``orca_frozen`` (per setting where both ran)."""
    out = {}
    for setting, g in episodes.groupby("setting"):
        o = g.pivot_table(index="seed", columns="policy", values="outcome", aggfunc="first")
        if {"orca", "orca_frozen"} <= set(o.columns):
            out[f"orca_frozen.{setting}.agreement_with_orca"] = float(
                (o["orca"] == o["orca_frozen"]).mean())
    return out


def _markdown(df: pd.DataFrame) -> str:
    """``df`` as a pipe table: a header row, a ``---`` rule, one row per frame row (each cell
    ``str`` of the value in the frame's common dtype, as ``DataFrame.values`` gives it)."""
    cols = [str(c) for c in df.columns]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(map(str, row)) + " |" for row in df.values.tolist()]
    return "\n".join(lines) + "\n"
