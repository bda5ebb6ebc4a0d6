"""The final-evaluation protocol: how every learned row of the main table is made.

Given a method (a reward -- built-in name or code file -- and a policy family), for every setting
and every *fresh* training seed:

1. train a policy from scratch under the Stage III training recipe (algorithm, K3 env-steps,
   training crowd size), through :func:`evonav.rl.workers.run_trainings` (the confined training
   path), in the row's setting;
2. evaluate it deterministically on the held-out ``test`` manifest (E episodes,
   :func:`evonav.sim.manifest.make_manifest`), at every H of ``human_nums``, in the same setting.

Results: :func:`run_protocol` returns the tidy table (one row per method x setting x H x training
seed: metrics, reward digest, recipe, preset, run folder); :func:`summarize_protocol` gives
mean, sample std over seeds (the paper's ± convention) and a 95 % t-interval (scipy.stats).

Cache: a run is identified by :func:`run_key` = hash of (reward digest, policy config, recipe,
setting, seed, budget, evaluation, code digest of ``evonav/{sim,rl,rewards}``). Its training is
checkpointed by ``run_trainings`` under ``cache_dir/checkpoints`` and its evaluation stored in
``cache_dir/<key>/eval/``; a run whose key is cached is neither trained nor evaluated again (also
across stages), and a killed stage resumes with the finished trainings and evaluations. The code
digest means an edit to the simulator, RL or reward code retrains everything (correct, if slow).

A training that fails (e.g. a reward that crashes) keeps its row with ``ok = False`` and the
worst metric tuple (:func:`evonav.rl.evaluate.failed_metrics`), so failures count against the
method rather than vanish from its mean.

Which failures are cached: those the *candidate* caused are kept like successes, since
retraining would fail the same way (its code raised, did not load, returned a wrong type, NaN
or a huge value, ran one reward call past its budget, or the training ran out of its memory
allowance -- the limits are part of the key). Failures of the *infrastructure* are not: a run
whose cached failure :func:`evonav.rl.workers.infrastructure_failure` flags (kind ``"crash"``:
the worker died or left no readable result; ``"internal"``: the worker failed with a builtin
reward or its confinement was refused; ``"timeout"`` of the whole training's wall clock, which
machine load decides and ``timeout_s`` is not in the key) is trained and evaluated again on the
next call, both its ``eval.json`` and its training checkpoint being ignored. A run that fails
that way every time costs one retraining per call, never a loop.
"""

from __future__ import annotations

import hashlib
import json
import math
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import pandas as pd

#: Metrics of the main table (SR CR TR fractions, NT s, PL m, ITR percent, SD m).
METRICS = ("SR", "CR", "TR", "NT", "PL", "ITR", "SD")
#: Code whose edits change training or evaluation results (part of every run key).
CODE_PACKAGES = ("sim", "rl", "rewards")


@dataclass(frozen=True)
class Method:
    """One row family of the main table.

    key: file-safe id (``crowdnav``, ``dsrnn``, ``evonav``, ...); label: row name in the table;
    reward: ``"builtin:<name>"`` or ``"file:<path>"`` (``{setting}`` in the path is replaced by
    the row's setting); policy: policy preset (:data:`evonav.rl.policies.POLICY_PRESETS`);
    train_steps: this method's K when it departs from the recipe's (None = the recipe's).
    """

    key: str
    label: str
    reward: str
    policy: str
    train_steps: int | None = None

    def __post_init__(self) -> None:
        if not self.key.replace("_", "").isalnum():
            raise ValueError(f"method key must be letters, digits and _, got {self.key!r}")
        if not (self.reward.startswith("builtin:") or self.reward.startswith("file:")):
            raise ValueError(f"method {self.key}: reward must be 'builtin:<name>' or "
                             f"'file:<path>', got {self.reward!r}")

    def reward_for(self, setting: str) -> tuple[dict[str, Any], str]:
        """``(RewardSpec dict, digest)`` of this method's reward in ``setting``. A file reward
        is read now (its code goes into the task, its SHA-256 into the digest)."""
        if self.reward.startswith("builtin:"):
            name = self.reward[8:]
            return ({"kind": "builtin", "name": name},
                    hashlib.sha256(f"builtin:{name}".encode()).hexdigest()[:16])
        path = Path(self.reward[5:].format(setting=setting))
        if not path.is_file():
            raise FileNotFoundError(f"method {self.key} ({setting}): no reward file {path}; run "
                                    f"the search stage that writes it first")
        src = path.read_text()
        return ({"kind": "candidate", "name": f"{self.key}-{setting}", "source": src},
                hashlib.sha256(src.encode()).hexdigest()[:16])


@dataclass(frozen=True)
class ProtocolConfig:
    """Everything that decides a protocol run (built once from params, see
    :func:`config_from_params`).

    train_seeds: fresh training seeds (disjoint from ``search_seeds``, every training seed the
    searches used); train_steps / algo / train_human_num: the training recipe (K env-steps,
    algorithm preset or dict, crowd size in training); human_nums: evaluated H; episodes: E
    seeds of the ``test`` manifest; sim: SimConfig overrides (the setting is added per row);
    workers / timeout_s / limits / torch_threads: how trainings run (torch_threads also in the
    evaluations); eval_batch_size: env slots stepped together in an evaluation (speed only, not
    part of the cache key); device: torch device of the
    trainings and evaluations ("cpu" | "cuda" | "auto"; not part of the cache key); cache_dir:
    the run cache; preset: params preset name (recorded in every row); flat_obs: train on flat
    observations (:mod:`evonav.rl.flatobs`; speed only, the same trained weights; not part of
    the cache key); bf16: bf16 autocast of the attention extractor in training
    (:mod:`evonav.rl.precision`; changes the trained weights, so part of the cache key when true
    for a policy it applies to).
    """

    train_seeds: tuple[int, ...]
    train_steps: int
    algo: Any
    train_human_num: int
    human_nums: tuple[int, ...]
    episodes: int
    sim: Mapping[str, Any] = field(default_factory=dict)
    search_seeds: tuple[int, ...] = ()
    workers: int = 2
    timeout_s: float | None = None
    limits: Mapping[str, Any] = field(default_factory=dict)
    torch_threads: int = 1
    eval_batch_size: int = 128
    device: str = "cpu"
    cache_dir: str = "runs/final_eval"
    preset: str = "?"
    flat_obs: bool = False
    bf16: bool = False

    def __post_init__(self) -> None:
        if not self.train_seeds or len(set(self.train_seeds)) != len(self.train_seeds):
            raise ValueError(f"final_eval.train_seeds must be distinct and non-empty, got "
                             f"{list(self.train_seeds)}")
        reused = sorted(set(self.train_seeds) & set(self.search_seeds))
        if reused:
            raise ValueError(f"final_eval.train_seeds {reused} were used in the search; the "
                             f"final evaluation needs fresh seeds")
        if self.train_steps < 1 or self.episodes < 1 or not self.human_nums:
            raise ValueError("train_steps and episodes must be >= 1 and human_nums non-empty")

    def recipe(self, method: Method | None = None) -> dict[str, Any]:
        """The training recipe (of ``method``: its own K if it sets one) as recorded in rows
        and run keys."""
        from evonav.rl.train import get_algo_config

        return {"algo": get_algo_config(self.algo).to_dict(),
                "train_steps": self.steps_for(method),
                "train_human_num": int(self.train_human_num)}

    def steps_for(self, method: Method | None) -> int:
        return int(method.train_steps if method is not None and method.train_steps
                   else self.train_steps)


def code_digest(root: Path | None = None) -> str:
    """SHA-256 (16 hex) of the sources in :data:`CODE_PACKAGES`."""
    root = root or Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for pkg in CODE_PACKAGES:
        for f in sorted((root / pkg).rglob("*.py")):
            h.update(str(f.relative_to(root)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def run_key(cfg: ProtocolConfig, reward_digest: str, method: Method, setting: str, seed: int,
            code: str) -> str:
    """Cache key of one training + evaluation (16 hex)."""
    from evonav.rl.policies import get_policy_config
    from evonav.rl.precision import bf16_applies

    blob: dict[str, Any] = {"reward": reward_digest, "policy": get_policy_config(method.policy).to_dict(),
            "recipe": cfg.recipe(method), "setting": setting, "seed": int(seed),
            "sim": dict(cfg.sim), "eval": {"episodes": cfg.episodes, "H": list(cfg.human_nums)},
            "limits": dict(cfg.limits), "code": code}
    if cfg.bf16 and bf16_applies(method.policy):  # absent when off: keys as before the option
        blob["bf16"] = True
    return hashlib.sha256(json.dumps(blob, sort_keys=True, default=repr).encode()).hexdigest()[:16]


@dataclass
class Run:
    """One planned run: a method in a setting with a training seed."""

    method: Method
    setting: str
    seed: int
    reward: dict[str, Any]
    digest: str
    key: str
    folder: Path  # cache folder

    @property
    def task_id(self) -> str:
        return f"fe-{self.method.key}-{self.setting}-s{self.seed}-{self.key}"


def plan(cfg: ProtocolConfig, methods: Sequence[Method], settings: Sequence[str]) -> list[Run]:
    """Every (method, setting, seed) run with its reward and cache key."""
    code = code_digest()
    runs = []
    for m in methods:
        for s in settings:
            spec, dig = m.reward_for(s)
            for seed in cfg.train_seeds:
                k = run_key(cfg, dig, m, s, seed, code)
                runs.append(Run(m, s, int(seed), spec, dig, k, Path(cfg.cache_dir) / k))
    return runs


def _sim(cfg: ProtocolConfig, setting: str, human_num: int | None = None) -> dict[str, Any]:
    d = {**dict(cfg.sim), "setting": setting}
    if human_num is not None:
        d["human_num"] = int(human_num)
    return d


def _train(cfg: ProtocolConfig, runs: Sequence[Run], log: Callable[[str], None]) -> dict[str, Any]:
    from evonav.rl.precision import bf16_applies
    from evonav.rl.workers import TrainTask, infrastructure_failure, run_trainings

    tasks = [TrainTask(task_id=r.task_id, reward={**r.reward, "limits": dict(cfg.limits) or None},
                       algo=cfg.algo, policy=r.method.policy,
                       sim=_sim(cfg, r.setting, cfg.train_human_num),
                       steps=cfg.steps_for(r.method),
                       seed=r.seed, outdir=str(r.folder / "train"), device=cfg.device,
                       flat_obs=bool(cfg.flat_obs),
                       bf16=bool(cfg.bf16) and bf16_applies(r.method.policy))
             for r in runs]
    if tasks:
        log(f"final_eval: {len(tasks)} trainings to run or resume ({cfg.workers} workers)")
    return run_trainings(tasks, max_workers=cfg.workers,
                         checkpoint_dir=Path(cfg.cache_dir) / "checkpoints",
                         limits=dict(cfg.limits) or None, timeout_s=cfg.timeout_s,
                         torch_threads=cfg.torch_threads,
                         retry_failed=infrastructure_failure,
                         on_result=lambda t, res: log(f"  trained {t.task_id}: ok={res.ok} "
                                                      f"{res.wall_s:.0f} s"))


def _evaluate(cfg: ProtocolConfig, run: Run, res: Any) -> dict[str, Any]:
    """Evaluate one trained run on the test manifest; store and return its record."""
    from evonav.rl.evaluate import evaluate_model, failed_metrics, load_policy
    from evonav.sim.config import SimConfig
    from evonav.sim.manifest import make_manifest
    from evonav.sim.metrics import summarize

    ev = run.folder / "eval"
    ev.mkdir(parents=True, exist_ok=True)
    per_h: dict[str, dict[str, float]] = {}
    if res.ok:
        from evonav.rl.train import resolve_device

        pol = load_policy(res.model_path, run.method.policy, name=run.method.key,
                          device=resolve_device(cfg.device))
        sim = SimConfig.from_dict(_sim(cfg, run.setting))
        episodes, _ = evaluate_model(pol, make_manifest("test", cfg.episodes), sim,
                                     human_nums=list(cfg.human_nums),
                                     batch_size=cfg.eval_batch_size,
                                     torch_threads=cfg.torch_threads,
                                     extra_columns={"train_seed": run.seed,
                                                    "method": run.method.key})
        episodes.to_csv(ev / "episodes.csv", index=False)
        for _, row in summarize(episodes).iterrows():
            per_h[str(int(row["H"]))] = {m: _num(row[m]) for m in METRICS + ("episodes",)}
    else:
        bad = failed_metrics()
        per_h = {str(h): {**{m: _num(bad[m]) for m in METRICS}, "episodes": 0}
                 for h in cfg.human_nums}
    rec = {"key": run.key, "ok": bool(res.ok), "per_h": per_h, "train": res.to_dict(),
           "failure": res.failure}
    from evonav.runrecord import write_json

    write_json(ev / "eval.json", rec)
    return rec


def _num(v: Any) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return None if math.isnan(f) else f


def _cached(run: Run) -> dict[str, Any] | None:
    """The stored record of ``run``; None when absent, corrupt, of another key, or a failure of
    the infrastructure (retried, see the module docstring)."""
    from evonav.rl.workers import infrastructure_failure

    p = run.folder / "eval" / "eval.json"
    if not p.is_file():
        return None
    try:
        d = json.loads(p.read_text())
    except ValueError:
        return None
    if not isinstance(d, dict) or d.get("key") != run.key:
        return None
    if not d.get("ok") and infrastructure_failure(d.get("failure")):
        return None
    return d


def run_protocol(cfg: ProtocolConfig, methods: Sequence[Method], settings: Sequence[str],
                 outdir: str | Path, *, log: Callable[[str], None] = lambda m: None
                 ) -> pd.DataFrame:
    """Train (or reuse) and evaluate every run; copy each run's artifacts to
    ``outdir/runs/<method>/<setting>/seed<k>/`` and return the tidy table (also written to
    ``outdir/tidy.csv``)."""
    outdir = Path(outdir)
    runs = plan(cfg, methods, settings)
    records: dict[str, dict[str, Any]] = {}
    todo = []
    for r in runs:
        c = _cached(r)
        if c is not None:
            records[r.key] = c
        else:
            todo.append(r)
    log(f"final_eval: {len(runs)} runs, {len(runs) - len(todo)} cached")
    results = _train(cfg, todo, log)
    for r in todo:
        records[r.key] = _evaluate(cfg, r, results[r.task_id])
        log(f"  evaluated {r.task_id}")
    rows = []
    for r in runs:
        rec = records[r.key]
        folder = _publish(r, outdir)
        tr = rec["train"]
        for h in cfg.human_nums:
            m = rec["per_h"][str(h)]
            rows.append({
                "method": r.method.key, "label": r.method.label, "setting": r.setting, "H": int(h),
                "train_seed": r.seed, "ok": bool(rec["ok"]),
                **{k: (np.nan if m.get(k) is None else m[k]) for k in METRICS},
                "episodes": m.get("episodes"), "manifest": f"test[0:{cfg.episodes}]",
                "reward": r.method.reward, "reward_digest": r.digest, "policy": r.method.policy,
                "algo": json.dumps(cfg.recipe()["algo"], sort_keys=True),
                "train_steps": cfg.steps_for(r.method), "train_human_num": int(cfg.train_human_num),
                "env_steps": tr.get("env_steps"), "train_wall_s": tr.get("wall_s"),
                "train_cpu_s": tr.get("cpu_s"), "train_gpu_s": tr.get("gpu_s", 0.0),
                "precision": (tr.get("extra") or {}).get("precision", "fp32"),
                "preset": cfg.preset, "run_key": r.key,
                "run_folder": str(folder),
            })
    tidy = pd.DataFrame(rows)
    outdir.mkdir(parents=True, exist_ok=True)
    tidy.to_csv(outdir / "tidy.csv", index=False)
    return tidy


#: Run files copied into the stage's output (the model too: a laptop model is ~100 kB).
PUBLISHED = ("train/train_result.json", "train/curve.csv", "train/model.zip", "eval/eval.json",
             "eval/episodes.csv")


def _publish(run: Run, outdir: Path) -> Path:
    dst = outdir / "runs" / run.method.key / run.setting / f"seed{run.seed}"
    dst.mkdir(parents=True, exist_ok=True)
    for rel in PUBLISHED:
        src = run.folder / rel
        if src.is_file():
            shutil.copy2(src, dst / Path(rel).name)
    return dst


def summarize_protocol(tidy: pd.DataFrame, confidence: float = 0.95) -> pd.DataFrame:
    """One row per (method, label, setting, H): ``<M>`` mean over training seeds, ``<M>_std``
    sample std (NaN with one seed), ``<M>_lo`` / ``<M>_hi`` the t-interval of the mean,
    ``n_seeds`` and ``n_failed``."""
    from scipy import stats

    out = []
    for key, g in tidy.groupby(["method", "label", "setting", "H"], sort=False):
        row: dict[str, Any] = dict(zip(("method", "label", "setting", "H"), key))
        row["n_seeds"] = int(g["train_seed"].nunique())
        row["n_failed"] = int((~g["ok"].astype(bool)).sum())
        for m in METRICS:
            v = g[m].to_numpy(dtype=float)
            v = v[np.isfinite(v)]
            mean = float(v.mean()) if v.size else math.nan
            sd = float(v.std(ddof=1)) if v.size > 1 else math.nan
            if v.size > 1 and sd > 0:
                lo, hi = stats.t.interval(confidence, v.size - 1, loc=mean, scale=sd / math.sqrt(v.size))
            else:
                lo = hi = mean if v.size > 1 else math.nan
            row.update({m: mean, f"{m}_std": sd, f"{m}_lo": float(lo), f"{m}_hi": float(hi)})
        out.append(row)
    return pd.DataFrame(out)


# ---------------------------------------------------------------------------------- from params
def search_seeds(params: Mapping[str, Any]) -> tuple[int, ...]:
    """Every training seed a search stage uses (any group's ``train_seeds`` but final_eval's)."""
    seeds: set[int] = set()
    for g, v in params.items():
        if g != "final_eval" and isinstance(v, Mapping) and v.get("train_seeds") is not None:
            seeds.update(int(s) for s in v["train_seeds"])
    return tuple(sorted(seeds))


def config_from_params(params: Mapping[str, Any]) -> ProtocolConfig:
    """``final_eval`` group on top of the recipe group it names (``recipe: stage3``): null
    entries take the recipe's ``train_steps``, ``algo``, ``human_num`` (training crowd),
    ``human_nums``, ``timeout_s``, ``device``, ``flat_obs`` and ``bf16``; ``episodes`` null = ``eval.episodes``,
    the evaluation batch is ``eval.batch_size``; the
    sandbox limits are the top-level ``sandbox`` group under ``final_eval.sandbox``."""
    fe = dict(params["final_eval"])
    rec = dict(params[fe.get("recipe", "stage3")])
    ev = dict(params.get("eval") or {})

    def pick(key: str, rkey: str | None = None, default: Any = None) -> Any:
        v = fe.get(key)
        return v if v is not None else rec.get(rkey or key, default)

    train_h = pick("human_num") or ev.get("human_num", 20)
    return ProtocolConfig(
        train_seeds=tuple(int(s) for s in fe["train_seeds"]),
        train_steps=int(pick("train_steps")), algo=pick("algo", default="ppo_laptop"),
        train_human_num=int(train_h),
        human_nums=tuple(int(h) for h in (pick("human_nums") or [ev.get("human_num", 20)])),
        episodes=int(fe.get("episodes") or ev.get("episodes", 100)),
        sim=dict(params.get("sim") or {}), search_seeds=search_seeds(params),
        workers=int(fe.get("workers", 2)), timeout_s=pick("timeout_s"),
        limits={**(params.get("sandbox") or {}), **(fe.get("sandbox") or {})},
        eval_batch_size=int(ev.get("batch_size") or 128),
        device=str(pick("device", default="cpu")), cache_dir=str(fe.get("cache_dir", "runs/final_eval")),
        preset=str(params.get("preset", "?")),
        flat_obs=_flag(pick("flat_obs", default=False), "flat_obs"),
        bf16=_flag(pick("bf16", default=False), "bf16"))


def _flag(v: Any, name: str) -> bool:
    if not isinstance(v, bool):
        raise ValueError(f"{name} must be true or false, got {v!r}")
    return v


def methods_from_params(params: Mapping[str, Any], keys: Sequence[str]) -> list[Method]:
    """The :class:`Method` of each key in ``final_eval.methods`` (policy null = the recipe's)."""
    fe = params["final_eval"]
    table = fe.get("methods") or {}
    default_policy = params[fe.get("recipe", "stage3")].get("policy", "crowdnav_laptop")
    out = []
    for k in keys:
        if k not in table:
            raise KeyError(f"final_eval.methods has no {k!r}; known: {sorted(table)}")
        d = table[k]
        out.append(Method(key=k, label=str(d.get("label", k)), reward=str(d["reward"]),
                          policy=str(d.get("policy") or default_policy),
                          train_steps=int(d["train_steps"]) if d.get("train_steps") else None))
    return out


__all__ = ["Method", "ProtocolConfig", "Run", "METRICS", "plan", "run_key", "code_digest",
           "run_protocol", "summarize_protocol", "config_from_params", "methods_from_params",
           "search_seeds"]
