"""The training-based refinement loop shared by Stage II (proxy A2C) and Stage III (full PPO).

Paper Alg. 1 lines 12-30, top to bottom, for a population of N lineages:

1. round g = 0..G-1: train a fresh policy for every candidate (and every training seed) for K
   env-steps with the candidate's reward — in parallel worker processes under the reward
   sandbox's limits; a candidate that fails during training gets its typed failure and *no*
   metrics (its error text is what the proposer sees next);
2. evaluate each trained policy deterministically on E scenarios of the stage's seed manifest
   (horizon T_short for Stage II, its outcomes counted at the full episode length:
   :mod:`evonav.rl.horizon`) and form M(r) = (SR, NT, PL, ITR, SD) (+ CR, TR), the mean across
   training seeds; the per-episode outcomes are kept for paired comparisons
   (``extra["scores"]``, :mod:`evonav.search.paired`);
3. each new version is judged against its parent (:mod:`evonav.search.keep`, params
   ``keep_rule``): with ``paired_se`` it is kept only when its paired gain in SR - CR over the
   same episodes exceeds ``keep_z`` standard errors of the stage's noise, else the lineage keeps
   its parent; the decision, the difference and its standard error are recorded
   (``extra["keep"]``); every version also records its selection score with its standard error
   and interval (``extra["score"]``, :mod:`evonav.search.uncertainty`);
4. if g < G-1: each lineage hands its current version (the one it kept) with its metric tuple
   (with units), the lineage's history (every version's metrics with their standard errors,
   the edit that made it, the keep decision) and, for a failed training, its error text to the
   proposer, which edits the code (an invalid edit keeps the base version; code already
   measured is not trained again);
5. after the last round: the proposer ranks (R2 / R3) the versions the rule keeps
   (:func:`evonav.search.keep.ranking_pool`: each lineage's current version for ``paired_se``,
   every measured version for ``revert_z``), one per code digest; a version whose training
   failed is never ranked as if measured: it comes last.

Every candidate version is evaluated before it is ranked: the refinement of the last round that
Alg. 1 writes is not made (it could not be measured). Checkpoints: every finished training
(``checkpoints/``), every evaluation (``rounds/gXX/<id>/eval.json``) and every finished round
(``rounds/gXX/round.json``); a restarted stage skips what is finished and, with the recorded LLM
transcript, reaches the same rankings.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import pandas as pd

from evonav import progress
from evonav.llm.base import Feedback, OpContext, Proposer
from evonav.runrecord import write_json
from evonav.search.keep import ranking_pool, walk
from evonav.search.lineage import edit_summary, history_text, quality
from evonav.search.paired import read_scores
from evonav.search.population import Individual
from evonav.search.refine_config import RefineConfig, config_from_group  # noqa: F401
from evonav.search.refine_rl import (METRIC_KEYS, default_evaluate, default_train,  # noqa: F401
                                     training_tasks)
from evonav.search.uncertainty import selection_score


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
                                   notes=f"from {i.id}", proposer=i.proposer,
                                   extra=_handoff(i))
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
            folder = self._round_dir(g) / ind.id
            ind.metrics, per_h = self.evaluate(cfg, ind, ok, folder)
            ind.extra["per_h"] = per_h
            ind.extra["train"] = [r.to_dict() for r in ok]
            scores = read_scores(folder / "episodes.csv", int(cfg.human_nums[0]))
            if scores is not None:
                ind.extra["scores"] = scores.to_dict()
        for ind in pop:
            rep = first[ind.digest]
            if rep is not ind:
                ind.metrics = dict(rep.metrics) if rep.metrics else None
                ind.failure = dict(rep.failure) if rep.failure else None
                ind.extra.update({k: rep.extra[k] for k in ("per_h", "train", "scores")
                                  if k in rep.extra})
                ind.extra["same_code_as"] = rep.id

    def _judge(self, g: int, pop: list[Individual]) -> None:
        """Record round g's keep decisions (``extra["keep"]``) and selection scores with their
        uncertainty (``extra["score"]``)."""
        n, s, rule = self._episodes(), len(self.cfg.train_seeds), self.cfg.keep()
        for k, ind in enumerate(pop):
            versions = [r[k] for r in self.rounds[:g]] + [ind]
            ind.extra["keep"] = walk(versions, rule, n, s)[1][-1].to_dict()
            ind.extra["score"] = (selection_score(ind, n, s, rule.seed_sd) if is_measured(ind)
                                  else None)

    def lineage(self, k: int, upto: int | None = None) -> list[Individual]:
        """The versions of lineage ``k`` in rounds 0..upto (default: all finished rounds)."""
        rounds = self.rounds if upto is None else self.rounds[: upto + 1]
        return [r[k] for r in rounds]

    def _episodes(self) -> int:
        return int(self.cfg.eval_episodes) * len(self.cfg.train_seeds)

    def _refine(self, g: int, pop: list[Individual]) -> list[Individual]:
        """Round g+1's population: each lineage's current version (the one the keep rule kept)
        edited by the proposer from its metrics, history, or error."""
        metrics = [i.metrics for i in pop if i.metrics]
        n, s, rule = self._episodes(), len(self.cfg.train_seeds), self.cfg.keep()
        progress.note(f"proposer refines {len(pop)} candidates")
        nxt = []
        for k in range(len(pop)):
            versions = self.lineage(k, g)
            base, records = walk(versions, rule, n, s)
            reverted, reason = base is not versions[-1], records[-1].reason
            self.log(f"{self.cfg.stage} lineage {k}: {reason}")
            seed = int(np.random.SeedSequence([self.cfg.seed, 7, g, k]).generate_state(1)[0])
            ctx = OpContext(stage=self.cfg.stage, generation=g, seed=seed,
                            tags={"candidate": base.id})
            m = {key: float(v) for key, v in (base.metrics or {}).items()
                 if key in METRIC_KEYS and v is not None}
            hist = history_text(versions, n, outcomes=[r.reason for r in records])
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
            child.extra["base"] = {"id": base.id, "reverted": reverted, "reason": reason}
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
                self._judge(g, pop)
                self._save_round(g, pop, self.costs[n0:])
                self.log(f"{self.cfg.stage} round {g}: " + ", ".join(
                    f"{i.id} SR={_f(i.metrics, 'SR')} CR={_f(i.metrics, 'CR')}" for i in pop))
            self.rounds.append(pop)
            if g < self.cfg.rounds - 1:
                nxt_done = self._round_dir(g + 1) / "round.json"
                pop = self._refine(g, pop) if not nxt_done.exists() else pop
        n, s = self._episodes(), len(self.cfg.train_seeds)
        lineages = [self.lineage(k) for k in range(len(self.rounds[0]))]
        return self._rank(ranking_pool(lineages, self.all_versions(), self.cfg.keep(), n, s))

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
                                     [{k: v for k, v in (i.metrics or {}).items()
                                       if k in METRIC_KEYS} for i in measured],
                                     context=OpContext(stage=self.cfg.stage,
                                                       generation=self.cfg.rounds, seed=seed))
        by_id = {i.id: i for i in measured}
        return [by_id[i] for i in ranking.order] + failed, ranking

    # ------------------------------------------------------------------ outputs
    def history_table(self) -> pd.DataFrame:
        """One row per (round, candidate): metrics, failure, lineage slot, the quality
        ``q = SR-CR`` with its standard error and interval (``q_se``, ``q_lo``, ``q_hi``:
        :func:`evonav.search.uncertainty.selection_score`), the share of episodes cut at
        T_short (``CUT``, Stage II with full-length outcomes), the edit, the keep decision on
        the version (``keep_rule``, ``keep_against``, ``keep_diff``, ``keep_se``,
        ``keep_margin``, ``keep_pairs``, ``keep_paired``, ``kept``, ``keep_reason``) and the
        base the next round refines (``next_base``, ``reverted`` = not the latest)."""
        rows = []
        n, s, rule = self._episodes(), len(self.cfg.train_seeds), self.cfg.keep()
        for g, pop in enumerate(self.rounds):
            for k, ind in enumerate(pop):
                row = {"round": g, "lineage": k, "id": ind.id, "failed": ind.failed,
                       "failure": (ind.failure or {}).get("message")}
                row.update({m: (ind.metrics or {}).get(m) for m in METRIC_KEYS})
                ok = is_measured(ind)
                sc = (ind.extra.get("score") or selection_score(ind, n, s, rule.seed_sd)) \
                    if ok else {}
                row["q"] = quality(ind.metrics) if ok else None
                row.update({c: sc.get(c) for c in ("q_se", "q_lo", "q_hi")})
                row["CUT"] = (ind.metrics or {}).get("CUT")
                row["same_code_as"] = ind.extra.get("same_code_as")
                row["edit"] = ind.extra.get("edit")
                base, records = walk(self.lineage(k, g), rule, n, s)
                rec = records[-1]
                row.update({"keep_rule": rec.rule, "keep_against": rec.against,
                            "keep_diff": rec.diff, "keep_se": rec.se, "keep_margin": rec.margin,
                            "keep_pairs": rec.n_pairs, "keep_paired": rec.paired,
                            "kept": rec.kept, "keep_reason": rec.reason})
                row["next_base"] = base.id
                row["reverted"] = base is not ind
                rows.append(row)
        return pd.DataFrame(rows)


def is_measured(ind: Individual) -> bool:
    """A candidate whose training ran and was evaluated (metrics present, no failure)."""
    return ind.failure is None and bool(ind.metrics)


def _handoff(ind: Individual) -> dict[str, Any]:
    """What an initial version records of the candidate it came from: the previous stage's
    selection score with its uncertainty (``extra["handoff"]``), or its Score1."""
    sc = ind.extra.get("score")
    if isinstance(sc, dict):
        return {"handoff": {"from": ind.id, **sc}}
    return {"handoff": {"from": ind.id, "score1": ind.score}} if ind.score is not None else {}


def _f(m: dict | None, k: str) -> str:
    v = (m or {}).get(k)
    return "nan" if v is None else f"{v:.2f}"
