"""The training-based refinement loop shared by Stage II (proxy A2C) and Stage III (full PPO).

Paper Alg. 1 lines 12-30, top to bottom, for a population of N lineages:

1. round g = 0..G-1: train a fresh policy for every candidate (and every training seed) for K
   env-steps with the candidate's reward — in parallel worker processes under the reward
   sandbox's limits; a candidate that fails during training gets its typed failure and *no*
   metrics (its error text is what the proposer sees next);
2. evaluate each trained policy deterministically on E scenarios of the stage's seed manifest
   (horizon T_short for Stage II) and form M(r) = (SR, NT, PL, ITR, SD) (+ CR, TR), the mean
   across training seeds;
3. if g < G-1: each lineage picks the version to refine (:mod:`evonav.search.lineage`: the
   latest, unless it is worse than the lineage's best beyond the evaluation's noise, then it
   reverts to the best) and hands its metric tuple (with units), the lineage's history (every
   version's metrics with their standard errors, the edit that made it, kept or reverted) and,
   for a failed training, its error text to the proposer, which edits the code (an invalid edit
   keeps the base version; code already measured is not trained again);
4. after the last round: the proposer ranks every measured version of every round (one per
   code digest) from their metrics (R2 / R3); a version whose training failed is never ranked
   as if measured: it comes last.

Every candidate version is evaluated before it is ranked: the refinement of the last round that
Alg. 1 writes is not made (it could not be measured). Checkpoints: every finished training
(``checkpoints/``), every evaluation (``rounds/gXX/<id>/eval.json``) and every finished round
(``rounds/gXX/round.json``); a restarted stage skips what is finished and, with the recorded LLM
transcript, reaches the same rankings.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import pandas as pd

from evonav import progress
from evonav.llm.base import Feedback, OpContext, Proposer
from evonav.rl.defaults import EVAL_BATCH_SIZE
from evonav.runrecord import write_json
from evonav.search.lineage import choose_base, edit_summary, history_text, quality, quality_se
from evonav.search.population import Individual
from evonav.search.refine_rl import (METRIC_KEYS, default_evaluate, default_train,  # noqa: F401
                                     training_tasks)


@dataclass(frozen=True)
class RefineConfig:
    """One training-based stage.

    stage: "stage2" or "stage3" (names ids, the seed manifest and accounting);
    rounds: G; train_steps: K env-steps per training; algo / policy: presets of
    :mod:`evonav.rl.train` / :mod:`evonav.rl.policies` (or dicts of fields);
    train_seeds: one training per seed and candidate (metrics = mean across seeds);
    eval_episodes: E scenarios of the ``stage`` manifest; horizon_steps: cut evaluation episodes
    at T_short steps (None = full episodes); human_nums: evaluate at these H; the first one is
    also the training crowd size and feeds the proposer; sim: SimConfig overrides; workers: parallel trainings; timeout_s: per
    training; limits: reward-sandbox limits (dict); seed: root seed of the proposer calls;
    backend: "process" (local worker processes) or "ray" (``pip install 'evonav[ray]'``;
    ray_address None starts a local instance; each training asks for ray_num_cpus CPUs and,
    when CUDA is present, one GPU); revert_z: a lineage reverts to its best version when the
    latest is worse by more than revert_z standard errors (:mod:`evonav.search.lineage`);
    device: torch device of trainings and evaluation ("cpu" | "cuda" | "auto"; not part of
    the fingerprint); eval_batch_size: env slots stepped together in an evaluation (params
    ``eval.batch_size``; speed only, not part of the fingerprint); flat_obs: train on flat
    observations (:mod:`evonav.rl.flatobs`; speed only, the same trained weights; not part of
    the fingerprint); bf16: bf16 autocast of the attention extractor in training
    (:mod:`evonav.rl.precision`; changes results: in the fingerprint when true); crowd: crowd
    sizes during training (:mod:`evonav.rl.crowd` spec; None = every env at ``human_nums[0]``;
    in the fingerprint when set).
    """

    stage: str = "stage2"
    rounds: int = 2
    train_steps: int = 8000
    algo: Any = "a2c_proxy"
    policy: Any = "proxy_a2c"
    train_seeds: tuple[int, ...] = (0,)
    eval_episodes: int = 50
    horizon_steps: int | None = 100
    human_nums: tuple[int, ...] = (20,)
    sim: dict[str, Any] = field(default_factory=dict)
    workers: int = 2
    timeout_s: float | None = None
    limits: dict[str, Any] = field(default_factory=dict)
    seed: int = 0
    torch_threads: int = 1
    backend: str = "process"
    ray_address: str | None = None
    ray_num_cpus: float = 1.0
    revert_z: float = 1.0
    device: str = "cpu"
    eval_batch_size: int = EVAL_BATCH_SIZE
    flat_obs: bool = False
    bf16: bool = False
    crowd: Any = None

    def __post_init__(self) -> None:
        from evonav.rl.crowd_schedule import crowd_spec

        object.__setattr__(self, "crowd", crowd_spec(self.crowd, f"{self.stage}.crowd"))
        if self.rounds < 1 or self.train_steps < 1 or self.eval_episodes < 1:
            raise ValueError("rounds, train_steps and eval_episodes must be >= 1")
        if not self.train_seeds or not self.human_nums:
            raise ValueError("train_seeds and human_nums must not be empty")
        if self.backend not in ("process", "ray"):
            raise ValueError(f"backend must be 'process' or 'ray', got {self.backend!r}")

    def fingerprint(self) -> dict[str, Any]:
        """The settings that decide results (where trainings run does not)."""
        d = asdict(self)
        for k in ("workers", "backend", "ray_address", "ray_num_cpus", "device", "eval_batch_size",
                  "flat_obs"):
            d.pop(k)
        if not self.train_bf16:  # absent when off: fingerprints as before the option
            d.pop("bf16")
        if self.crowd is None:
            d.pop("crowd")
        return json.loads(json.dumps(d, default=repr))

    @property
    def train_bf16(self) -> bool:
        """Whether the trainings run with bf16 autocast (on, and the policy has the attention
        extractor: :func:`evonav.rl.precision.bf16_applies`)."""
        from evonav.rl.precision import bf16_applies

        return bool(self.bf16) and bf16_applies(self.policy)


def config_from_group(params: Mapping[str, Any], stage: str, *, algo: str, policy: str,
                      horizon_steps: int | None, extra_human_nums: Sequence[int] = ()
                      ) -> RefineConfig:
    """Map a params group (``stage2`` / ``stage3``) onto a :class:`RefineConfig`.

    The training crowd size is ``<stage>.human_num`` (default ``eval.human_num``); it comes
    first in ``human_nums``, followed by ``extra_human_nums`` (other evaluated counts).
    ``algo`` / ``policy`` / ``horizon_steps`` are the defaults when the group omits them.
    """
    s = params[stage]
    h = int(s.get("human_num") or params.get("eval", {}).get("human_num", 20))
    hs = [h] + [int(x) for x in extra_human_nums if int(x) != h]
    return RefineConfig(stage=stage, rounds=int(s["rounds"]), train_steps=int(s["train_steps"]),
                        algo=s.get("algo", algo), policy=s.get("policy", policy),
                        train_seeds=tuple(int(x) for x in s.get("train_seeds", [0])),
                        eval_episodes=int(s["eval_episodes"]), horizon_steps=horizon_steps,
                        human_nums=tuple(hs), sim=dict(params.get("sim") or {}),
                        workers=int(s.get("workers", 2)), timeout_s=s.get("timeout_s"),
                        limits={**(params.get("sandbox") or {}), **(s.get("sandbox") or {})},
                        backend=s.get("backend", "process"), ray_address=s.get("ray_address"),
                        revert_z=float(s.get("revert_z", 1.0)),
                        device=str(s.get("device", "cpu")),
                        flat_obs=_flag(s, "flat_obs", stage), bf16=_flag(s, "bf16", stage),
                        crowd=s.get("crowd"),
                        eval_batch_size=int((params.get("eval") or {}).get("batch_size")
                                            or EVAL_BATCH_SIZE),
                        seed=int(params.get("seed", 0)))


def _flag(group: Mapping[str, Any], key: str, where: str) -> bool:
    v = group.get(key, False)
    if not isinstance(v, bool):
        raise ValueError(f"{where}.{key} must be true or false, got {v!r}")
    return v


def focus_note(m: dict[str, float], population: Sequence[dict[str, float]]) -> str:
    """A one-line focus for the proposer: the candidate's weakest dimension relative to the
    population (collisions, timeouts, intrusions, then efficiency)."""
    def worse(key: str, sign: int) -> bool:
        vals = [p.get(key) for p in population if p.get(key) is not None and math.isfinite(p[key])]
        v = m.get(key)
        return bool(vals) and v is not None and math.isfinite(v) and sign * v > sign * float(np.median(vals))

    if m.get("failed"):
        return "the reward crashed during training; make it robust and keep it bounded"
    if m.get("CR", 0) >= 0.2 or worse("CR", +1):
        return "too many collisions: strengthen safety near humans"
    if m.get("TR", 0) >= 0.2 or worse("TR", +1):
        return "too many timeouts: strengthen goal progress or add a time cost"
    if worse("ITR", +1):
        return "frequent intrusions into predicted human paths: penalise them more"
    return "improve efficiency (navigation time, path length) without losing safety"


class RefineSearch:
    """One training-based refinement stage in ``outdir`` (see the module docstring).

    ``train`` and ``evaluate`` are injectable for tests; by default they are
    :func:`default_train` (parallel worker processes) and :func:`default_evaluate`.
    """

    def __init__(self, cfg: RefineConfig, proposer: Proposer, initial: Sequence[Individual],
                 outdir: str | Path, *, train: Callable | None = None,
                 evaluate: Callable | None = None, log: Callable[[str], None] | None = None):
        if not initial:
            raise ValueError("the refinement stage needs at least one candidate")
        self.cfg = cfg
        self.proposer = proposer
        self.outdir = Path(outdir)
        self.train = train or default_train
        self.evaluate = evaluate or default_evaluate
        self.log = log or (lambda msg: None)
        tag = "s2" if cfg.stage == "stage2" else "s3" if cfg.stage == "stage3" else cfg.stage
        self.tag = tag
        self.initial = [Individual(id=f"{tag}-r00-c{k:02d}", generation=0, source=i.source,
                                   func_name=i.func_name, operation="initial", parents=(i.id,),
                                   notes=f"from {i.id}", proposer=i.proposer)
                        for k, i in enumerate(initial)]
        self.rounds: list[list[Individual]] = []
        self.costs: list[dict[str, Any]] = []

    # ------------------------------------------------------------------ one round
    def _round_dir(self, g: int) -> Path:
        return self.outdir / "rounds" / f"g{g:02d}"

    def _measure(self, g: int, pop: list[Individual]) -> None:
        """Train and evaluate every candidate of round g (sets ind.metrics / failure).

        Candidates with the same code (digest) share one training: the first is trained, the
        others copy its result and record ``extra["same_code_as"]`` (a clone never costs a
        training)."""
        cfg = self.cfg
        first: dict[str, Individual] = {i.digest: i for r in self.rounds[:g] for i in r
                                        if "same_code_as" not in i.extra}
        todo = []
        for ind in pop:
            if ind.digest not in first:
                first[ind.digest] = ind
                todo.append(ind)
        results = (self.train(cfg, todo, self._round_dir(g), self.outdir / "checkpoints")
                   if todo else {})
        for ind in todo:
            runs = results[ind.id]
            for res in runs:
                self.costs.append({"stage": cfg.stage, "round": g, "candidate": ind.id,
                                   "seed": res.seed, "env_steps": res.env_steps,
                                   "wall_s": res.wall_s, "cpu_s": res.cpu_s,
                                   "gpu_s": getattr(res, "gpu_s", 0.0), "device": res.device,
                                   "ok": res.ok})
            ok = [r for r in runs if r.ok]
            if not ok:
                f = runs[0].failure or {"kind": "crash", "message": "training failed"}
                ind.failure = {"kind": f.get("kind", "crash"), "message": f.get("message", ""),
                               "detail": str(f.get("detail", ""))[-2000:]}
                ind.metrics = None
                continue
            progress.note(f"evaluating {ind.id}")
            ind.metrics, per_h = self.evaluate(cfg, ind, ok, self._round_dir(g) / ind.id)
            ind.extra["per_h"] = per_h
            ind.extra["train"] = [r.to_dict() for r in ok]
        for ind in pop:
            rep = first[ind.digest]
            if rep is not ind:
                ind.metrics = dict(rep.metrics) if rep.metrics else None
                ind.failure = dict(rep.failure) if rep.failure else None
                ind.extra.update({k: rep.extra[k] for k in ("per_h", "train") if k in rep.extra})
                ind.extra["same_code_as"] = rep.id

    def lineage(self, k: int, upto: int | None = None) -> list[Individual]:
        """The versions of lineage ``k`` in rounds 0..upto (default: all finished rounds)."""
        rounds = self.rounds if upto is None else self.rounds[: upto + 1]
        return [r[k] for r in rounds]

    def _episodes(self) -> int:
        return int(self.cfg.eval_episodes) * len(self.cfg.train_seeds)

    def _refine(self, g: int, pop: list[Individual]) -> list[Individual]:
        """Round g+1's population: each lineage's base version (latest, or its best after a
        worse result) edited by the proposer from its metrics, history, or error."""
        metrics = [i.metrics for i in pop if i.metrics]
        n, z = self._episodes(), self.cfg.revert_z
        progress.note(f"proposer refines {len(pop)} candidates")
        nxt = []
        for k in range(len(pop)):
            versions = self.lineage(k, g)
            dec = choose_base(versions, n, z)
            base = dec.base
            if dec.reverted:
                self.log(f"{self.cfg.stage} lineage {k}: {dec.reason}")
            seed = int(np.random.SeedSequence([self.cfg.seed, 7, g, k]).generate_state(1)[0])
            ctx = OpContext(stage=self.cfg.stage, generation=g, seed=seed,
                            tags={"candidate": base.id})
            m = {key: float(v) for key, v in (base.metrics or {}).items()
                 if key in METRIC_KEYS and v is not None}
            hist = history_text(versions, n, z)
            if base.failed or not m:
                f = base.failure or {}
                fb = Feedback(error=f"{f.get('kind', 'error')}: {f.get('message', '')}",
                              focus=focus_note({"failed": 1.0}, metrics), history=hist)
            else:
                fb = Feedback(metrics=m, focus=focus_note(base.metrics or {}, metrics),
                              history=hist)
            prop = self.proposer.refine(base.view(), fb, context=ctx)
            cid = f"{self.tag}-r{g + 1:02d}-c{k:02d}"
            if prop.valid:
                child = Individual.from_proposal(prop, cid, g + 1)
                child.extra["edit"] = edit_summary(base.source, child.source)
            else:  # keep the base version
                child = Individual(id=cid, generation=g + 1, source=base.source,
                                   func_name=base.func_name, operation="refine",
                                   parents=(base.id,),
                                   notes="refinement invalid; base version kept: "
                                         + "; ".join(prop.failures[-1:]),
                                   proposer=prop.proposer)
                child.extra["edit"] = "refinement invalid; base version kept"
            child.extra["base"] = {"id": base.id, "reverted": dec.reverted, "reason": dec.reason}
            nxt.append(child)
        return nxt

    # ------------------------------------------------------------------ resume
    def _load_round(self, g: int) -> list[Individual] | None:
        p = self._round_dir(g) / "round.json"
        if not p.exists():
            return None
        state = json.loads(p.read_text())
        if state.get("config") != self.cfg.fingerprint():
            raise ValueError(f"{p} was made with other settings; use a fresh output folder")
        self.costs.extend(state.get("costs", []))
        return [Individual.from_dict(d) for d in state["candidates"]]

    def _save_round(self, g: int, pop: list[Individual], costs: list[dict]) -> None:
        write_json(self._round_dir(g) / "round.json",
                   {"round": g, "config": self.cfg.fingerprint(),
                    "candidates": [i.to_dict() for i in pop], "costs": costs})

    # ------------------------------------------------------------------ the loop
    def run(self) -> tuple[list[Individual], Any]:
        """Run (or resume) all rounds; return (final population, proposer Ranking)."""
        pop = self.initial
        for g in range(self.cfg.rounds):
            progress.update(self.cfg.stage, "round", g, self.cfg.rounds)
            done = self._load_round(g)
            if done is not None:
                pop = done
                self.log(f"{self.cfg.stage} round {g}: loaded")
            else:
                n0 = len(self.costs)
                self._measure(g, pop)
                self._save_round(g, pop, self.costs[n0:])
                self.log(f"{self.cfg.stage} round {g}: " + ", ".join(
                    f"{i.id} SR={_f(i.metrics, 'SR')} CR={_f(i.metrics, 'CR')}" for i in pop))
            self.rounds.append(pop)
            if g < self.cfg.rounds - 1:
                nxt_done = self._round_dir(g + 1) / "round.json"
                pop = self._refine(g, pop) if not nxt_done.exists() else pop
        return self._rank(self.all_versions())

    def all_versions(self) -> list[Individual]:
        """Every version of every round, one per code digest (its first measurement)."""
        seen: set[str] = set()
        out = []
        for r in self.rounds:
            for i in r:
                if i.digest not in seen:
                    seen.add(i.digest)
                    out.append(i)
        return out

    def _rank(self, pool: Sequence[Individual]) -> tuple[list[Individual], Any]:
        """The proposer ranks the measured candidates of ``pool``; failed ones follow, unranked."""
        seed = int(np.random.SeedSequence([self.cfg.seed, 8]).generate_state(1)[0])
        measured = [i for i in pool if is_measured(i)]
        failed = [i for i in pool if not is_measured(i)]
        if not measured:
            raise RuntimeError(f"{self.cfg.stage}: no candidate's training succeeded; nothing "
                               "can be ranked. Failures: " + "; ".join(
                                   f"{i.id}: {(i.failure or {}).get('message', '?')}"
                                   for i in failed[:5]))
        ranking = self.proposer.rank([i.view() for i in measured],
                                     [i.metrics or {} for i in measured],
                                     context=OpContext(stage=self.cfg.stage,
                                                       generation=self.cfg.rounds, seed=seed))
        by_id = {i.id: i for i in measured}
        return [by_id[i] for i in ranking.order] + failed, ranking

    # ------------------------------------------------------------------ outputs
    def history_table(self) -> pd.DataFrame:
        """One row per (round, candidate): metrics, failure, lineage slot, the quality
        ``SR-CR`` with its standard error, the edit, and the base the next round refines."""
        rows = []
        n, z = self._episodes(), self.cfg.revert_z
        for g, pop in enumerate(self.rounds):
            for k, ind in enumerate(pop):
                row = {"round": g, "lineage": k, "id": ind.id, "failed": ind.failed,
                       "failure": (ind.failure or {}).get("message")}
                row.update({m: (ind.metrics or {}).get(m) for m in METRIC_KEYS})
                ok = is_measured(ind)
                row["q"] = quality(ind.metrics) if ok else None
                row["q_se"] = quality_se(ind.metrics, n) if ok else None
                row["same_code_as"] = ind.extra.get("same_code_as")
                row["edit"] = ind.extra.get("edit")
                dec = choose_base(self.lineage(k, g), n, z)
                row["next_base"] = dec.base.id
                row["reverted"] = dec.reverted
                rows.append(row)
        return pd.DataFrame(rows)


def is_measured(ind: Individual) -> bool:
    """A candidate whose training ran and was evaluated (metrics present, no failure)."""
    return ind.failure is None and bool(ind.metrics)


def _f(m: dict | None, k: str) -> str:
    v = (m or {}).get(k)
    return "nan" if v is None else f"{v:.2f}"
