"""What the reward-design baselines (Eureka, CARD) share: their settings, the component form of a
candidate, full training through :func:`evonav.rl.workers.run_trainings`, the statistics read
from a training, cost rows and the winner's hand-over files.

Candidate form: the model writes ``compute_reward(inst, traj) -> (total, components)``;
:func:`with_components` renames it ``compute_reward_terms`` and appends a
``compute_reward(inst, traj) -> float`` returning the total, so the module is an ordinary reward
everywhere else (smoke test, TPE re-scoring, the final protocol's retraining) and training logs
its components (:mod:`evonav.rl.components`).

Training recipe and budget are Stage III's (``stage3`` group: algo, policy, train_steps,
human_num, train_seeds, timeout_s, workers) unless the method's group overrides a key.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from evonav.rl.defaults import EVAL_BATCH_SIZE
from evonav.runrecord import write_json

#: Keys taken from the ``stage3`` group unless the method's group sets them.
RECIPE_KEYS = ("train_steps", "algo", "policy", "human_num", "train_seeds", "timeout_s",
               "workers", "backend", "ray_address")
TERMS_FUNC = "compute_reward_terms"  # = evonav.rl.components.TERMS_FUNC (no rl import here)

_WRAPPER = '''

def compute_reward(inst, traj):
    """The total of compute_reward_terms (its components are logged during training)."""
    out = compute_reward_terms(inst, traj)
    if not (isinstance(out, tuple) and len(out) == 2 and isinstance(out[1], dict)):
        raise TypeError("compute_reward must return (total, components) with components a dict")
    return out[0]
'''


@dataclass(frozen=True)
class TrainingConfig:
    """How every candidate of a baseline is trained (Stage III's recipe of the preset).

    stage: "eureka" / "card" (ids, accounting); setting: simulator setting; train_steps: env-steps
    per training; algo / policy: presets; human_num: training crowd size; train_seeds: one
    training per seed (statistics = mean over seeds); sim: SimConfig overrides; workers:
    parallel trainings; timeout_s: per training; limits: sandbox limits; seed: root seed;
    eval_batch_size: env slots stepped together in an evaluation (params ``eval.batch_size``;
    speed only, not part of the fingerprint); flat_obs: train on flat observations
    (``stage3.flat_obs``, :mod:`evonav.rl.flatobs`; speed only, not part of the fingerprint);
    bf16: bf16 autocast of the attention extractor (``stage3.bf16``, :mod:`evonav.rl.precision`;
    changes results: in the fingerprint when true); device: torch device of the trainings
    (``stage3.device`` unless the method's group sets one: cpu | cuda | auto; where trainings
    run, not part of the fingerprint, as in Stage II / III).
    """

    stage: str = "eureka"
    setting: str = "random"
    train_steps: int = 1024
    algo: Any = "ppo_laptop"
    policy: Any = "crowdnav_laptop"
    human_num: int = 5
    train_seeds: tuple[int, ...] = (0,)
    sim: dict[str, Any] = field(default_factory=dict)
    workers: int = 2
    timeout_s: float | None = None
    limits: dict[str, Any] = field(default_factory=dict)
    seed: int = 0
    backend: str = "process"
    ray_address: str | None = None
    eval_batch_size: int = EVAL_BATCH_SIZE
    flat_obs: bool = False
    bf16: bool = False
    crowd: Any = None
    device: str = "cpu"

    def __post_init__(self) -> None:
        from evonav.rl.crowd_schedule import crowd_spec

        object.__setattr__(self, "crowd", crowd_spec(self.crowd, f"{self.stage}.crowd"))

    def fingerprint(self) -> dict[str, Any]:
        d = asdict(self)
        for k in ("workers", "backend", "ray_address", "eval_batch_size", "flat_obs", "device"):
            d.pop(k)
        if not self.train_bf16:  # absent when off: fingerprints as before the option
            d.pop("bf16")
        if self.crowd is None:
            d.pop("crowd")
        return json.loads(json.dumps(d, default=repr))

    @property
    def train_bf16(self) -> bool:
        """bf16 on and the policy has the attention extractor (:mod:`evonav.rl.precision`)."""
        from evonav.rl.precision import bf16_applies

        return bool(self.bf16) and bf16_applies(self.policy)

    def sim_dict(self) -> dict[str, Any]:
        return {**self.sim, "setting": self.setting, "human_num": int(self.human_num)}


def training_config(params: Mapping[str, Any], stage: str, setting: str) -> TrainingConfig:
    """The :class:`TrainingConfig` of ``stage`` (group ``params[stage]`` over ``stage3``)."""
    s3, g = dict(params.get("stage3") or {}), dict(params[stage])
    r = {k: g.get(k, s3.get(k)) for k in RECIPE_KEYS}
    h = r["human_num"] or params.get("eval", {}).get("human_num", 20)
    return TrainingConfig(stage=stage, setting=str(setting), train_steps=int(r["train_steps"]),
                          algo=r["algo"] or "ppo_laptop", policy=r["policy"] or "crowdnav_laptop",
                          human_num=int(h),
                          train_seeds=tuple(int(x) for x in (r["train_seeds"] or [0])),
                          sim=dict(params.get("sim") or {}), workers=int(r["workers"] or 2),
                          timeout_s=r["timeout_s"], limits=dict(g.get("sandbox") or {}),
                          seed=int(params.get("seed", 0)), backend=r["backend"] or "process",
                          ray_address=r["ray_address"],
                          eval_batch_size=int((params.get("eval") or {}).get("batch_size")
                                              or EVAL_BATCH_SIZE),
                          flat_obs=bool(s3.get("flat_obs", False)), bf16=_bf16(s3),
                          crowd=g.get("crowd", s3.get("crowd")),
                          device=str(g.get("device", s3.get("device")) or "cpu"))


def _bf16(s3: Mapping[str, Any]) -> bool:
    v = s3.get("bf16", False)
    if not isinstance(v, bool):
        raise ValueError(f"stage3.bf16 must be true or false, got {v!r}")
    return v


# ----------------------------------------------------------------------------- candidates

def with_components(source: str) -> str:
    """The component form of ``source`` (see the module docstring). Raises ``CandidateError``
    when the code does not load or defines no reward function."""
    from evonav.rewards.loader import load_candidate

    cand = load_candidate(source)
    code = cand.source
    if cand.func_name != TERMS_FUNC:
        pat = re.compile(rf"^def\s+{re.escape(cand.func_name)}\s*\(", re.M)
        code, k = pat.subn(f"def {TERMS_FUNC}(", code, count=1)
        if k != 1:  # pragma: no cover - the loader found it at top level
            raise ValueError(f"could not rename {cand.func_name}")
    if re.search(r"^def\s+compute_reward\s*\(", code, re.M):
        from evonav.rewards.errors import CandidateError

        raise CandidateError("forbidden", "define the reward once, as compute_reward(inst, traj)")
    return code.rstrip("\n") + "\n" + _WRAPPER


def prepare(text: str, checker: Callable[[str, str], Any]) -> tuple[str, str | None]:
    """``(source, error)`` for an answer: extracted, put in component form and checked (load +
    smoke test by ``checker``); ``error`` is None when it may be trained."""
    from evonav.rewards.errors import CandidateError
    from evonav.rewards.loader import extract_code

    try:
        code = extract_code(text)
        source = with_components(code)
    except CandidateError as e:
        return (locals().get("code") or text), e.feedback()
    res = checker(source, "compute_reward")
    return source, (None if res.ok else res.error)


# ----------------------------------------------------------------------------- training

def train_all(cfg: TrainingConfig, cands: Sequence[tuple[str, str]], round_dir: Path,
              ckpt_dir: Path) -> dict[str, list[Any]]:
    """Train every ``(id, source)`` once per training seed, in parallel confined workers;
    returns ``{id: [TrainResult per seed]}``. Finished trainings are checkpointed in
    ``ckpt_dir`` and reused by a restarted run, except a failure of the machinery (a crashed
    worker, the training's wall-clock ``timeout_s``), which trains again."""
    from evonav.rl.workers import TrainTask, infrastructure_failure, run_trainings

    tasks = [TrainTask(task_id=f"{cid}-seed{s}",
                       reward={"kind": "candidate", "name": cid, "source": src,
                               "limits": cfg.limits or None, "components": TERMS_FUNC},
                       algo=cfg.algo, policy=cfg.policy, sim=cfg.sim_dict(),
                       steps=int(cfg.train_steps), seed=int(s),
                       outdir=str(round_dir / cid / f"seed{s}"), flat_obs=bool(cfg.flat_obs),
                       bf16=cfg.train_bf16, crowd=cfg.crowd, device=cfg.device)
             for cid, src in cands for s in cfg.train_seeds]
    if not tasks:
        return {}
    res = run_trainings(tasks, backend=cfg.backend, max_workers=cfg.workers,
                        checkpoint_dir=ckpt_dir, limits=cfg.limits or None,
                        timeout_s=cfg.timeout_s, ray_address=cfg.ray_address,
                        retry_failed=infrastructure_failure)
    return {cid: [res[f"{cid}-seed{s}"] for s in cfg.train_seeds] for cid, _ in cands}


def failure_text(runs: Sequence[Any]) -> str | None:
    """The first failure of a candidate's trainings as ``kind: message`` (None if all ran)."""
    for r in runs:
        if not r.ok:
            f = r.failure or {}
            return f"{f.get('kind', 'crash')}: {f.get('message', 'training failed')}"
    return None


def _finite(v: Any) -> float | None:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def training_success(runs: Sequence[Any]) -> float | None:
    """Eureka's score: the maximum over training of the success rate, mean over training seeds;
    None when a training failed or no episode ended. The success rate is read per tenth of
    training (the component windows, what the reflection shows as the task score); runs without
    component windows fall back to the learning-curve rows (about 1/100 of training each, whose
    maximum is noisier)."""
    if not runs or any(not r.ok for r in runs):
        return None
    per = []
    for r in runs:
        rows = ((r.extra or {}).get("components") or {}).get("rows") or r.curve
        vals = [x for x in (_finite(row.get("SR")) for row in rows) if x is not None]
        if not vals:
            return None
        per.append(max(vals))
    return float(np.mean(per))


def final_rates(runs: Sequence[Any]) -> dict[str, float]:
    """SR / CR / TR of the last curve row with episodes, mean over seeds."""
    out: dict[str, list[float]] = {"SR": [], "CR": [], "TR": []}
    for r in runs:
        rows = [row for row in r.curve if _finite(row.get("SR")) is not None]
        if rows:
            for k in out:
                v = _finite(rows[-1].get(k))
                if v is not None:
                    out[k].append(v)
    return {k: float(np.mean(v)) for k, v in out.items() if v}


def rates_line(rates: Mapping[str, float]) -> str:
    if not rates:
        return "No episode ended during training."
    return ("Outcome rates in the last window of training: "
            + " ".join(f"{k}={rates[k]:.3f}" for k in ("SR", "CR", "TR") if k in rates))


def component_rows(runs: Sequence[Any]) -> list[dict[str, float]]:
    """The component windows of the first training seed (what the reflection shows)."""
    for r in runs:
        comp = (r.extra or {}).get("components") or {}
        if comp.get("rows"):
            return list(comp["rows"])
    return []


def stats_text(runs: Sequence[Any]) -> str:
    """Eureka's reflection lines: per component, the window values and Max / Mean / Min; then
    the task score (success rate) and the episode length from the learning curve."""
    from evonav.rl.components import summarise

    rows = component_rows(runs)
    lines = []
    summ = summarise(rows)
    for name, s in summ.items():
        if name in ("SR", "ep_len") or not s["values"]:
            continue
        label = "total reward" if name == "total" else f"component {name}"
        lines.append(f"{label}: {_series(s)}")
    for key, label in (("SR", "task score (success rate)"), ("ep_len", "episode length (steps)")):
        if key in summ and summ[key]["values"]:
            lines.append(f"{label}: {_series(summ[key])}")
    return "\n".join(lines) if lines else "(no statistics: no training window completed)"


def _series(s: Mapping[str, Any]) -> str:
    return (f"[{', '.join(f'{v:.3g}' for v in s['values'])}], Max: {s['max']:.3g}, "
            f"Mean: {s['mean']:.3g}, Min: {s['min']:.3g}")


def cost_rows(stage: str, iteration: int, cid: str, runs: Sequence[Any]) -> list[dict[str, Any]]:
    """Rows of ``costs.csv`` in Stage II/III's format (one per training)."""
    return [{"stage": stage, "round": iteration, "candidate": cid, "seed": r.seed,
             "env_steps": r.env_steps, "wall_s": r.wall_s, "cpu_s": r.cpu_s,
             "gpu_s": getattr(r, "gpu_s", 0.0), "device": r.device, "ok": r.ok} for r in runs]


def write_best(outdir: Path, cid: str, source: str, score: float, **meta: Any) -> None:
    """``best/reward.py`` + ``best/meta.json`` (id, digest, score, ...) for the final protocol."""
    from evonav.search.population import source_digest

    best = outdir / "best"
    best.mkdir(parents=True, exist_ok=True)
    (best / "reward.py").write_text(source)
    write_json(best / "meta.json", {"id": cid, "digest": source_digest(source),
                                    "score": float(score), **meta})


def designer_record(text: str) -> dict[str, Any]:
    """``{"offline_edit": record}`` for an answer of the offline designer (what it read, which
    rule fired and why, the edits: :func:`evonav.llm.offline.reward_design.edit_record`), kept in
    the iteration files; ``{}`` for a model's answer, so those files stay as they were."""
    from evonav.llm.offline.reward_design import edit_record

    rec = edit_record(text)
    return {} if rec is None else {"offline_edit": rec}


def load_json(path: Path) -> Any | None:
    return json.loads(path.read_text()) if path.exists() else None


__all__ = ["TrainingConfig", "training_config", "with_components", "prepare", "train_all",
           "failure_text", "training_success", "final_rates", "rates_line", "stats_text",
           "cost_rows", "write_best", "component_rows", "load_json", "designer_record",
           "TERMS_FUNC"]
