"""A multi-fidelity scheduler over fixed candidates: asynchronous successive halving (ASHA).

Instead of EvoNav's three fixed stages (Score1 for all, Stage II for the top N2, Stage III for
the top N3), every candidate climbs a *ladder* of fidelities, cheapest first, and goes on to the
next rung only while it is among the best ``1 / reduction_factor`` of the candidates measured at
its current rung so far. The promotion decisions are Optuna's
(:class:`optuna.pruners.SuccessiveHalvingPruner`), not ours: each candidate is one Optuna trial,
and its value at rung ``k`` is reported at step ``reduction_factor ** k`` with ``min_resource =
1``, so that the pruner decides once per rung.

What differs from a textbook ASHA, and why:

- a rung is a fresh training at that fidelity, not a resumed one: our fidelities differ in
  recipe (algorithm, crowd schedule over the whole run, evaluation), so a cheap rung is not a
  prefix of an expensive one. Each measurement therefore costs the rung's full ``env_steps``;
- candidates are measured one after another, in the given order (the caller passes Stage I's
  ranking), so the order matters: Optuna promotes the first ``reduction_factor - 1`` trials of a
  rung when they are the best so far (it cannot pause a trial);
- a hard budget: a measurement that would exceed ``budget_env_steps`` is not started, and the
  schedule ends there. The pick is the candidate with the highest value at the highest rung any
  candidate reached (ties: the earlier in the order), so a schedule always deploys one
  candidate measured at the most expensive fidelity it could afford.

Units: ``env_steps`` are simulator steps of training (all of a rung's seeds together); values
are the rung's outcome, higher is better (q = SR - CR in our use).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Callable, Sequence

__all__ = ["Rung", "ScheduleConfig", "Measurement", "ScheduleResult", "run_asha"]


@dataclass(frozen=True)
class Rung:
    """One fidelity of the ladder: its ``name`` and what measuring one candidate there costs
    (``env_steps``, training env-steps of all of the rung's seeds)."""

    name: str
    env_steps: int

    def __post_init__(self) -> None:
        if int(self.env_steps) < 0:
            raise ValueError(f"rung {self.name}: env_steps must be >= 0, got {self.env_steps}")


@dataclass(frozen=True)
class ScheduleConfig:
    """``reduction_factor``: eta, keep the best 1/eta at each rung (>= 2);
    ``budget_env_steps``: the most env-steps the schedule may spend (None = no cap)."""

    reduction_factor: int = 3
    budget_env_steps: int | None = None

    def __post_init__(self) -> None:
        if int(self.reduction_factor) < 2:
            raise ValueError(f"reduction_factor must be >= 2, got {self.reduction_factor}")
        if self.budget_env_steps is not None and int(self.budget_env_steps) < 0:
            raise ValueError(f"budget_env_steps must be >= 0, got {self.budget_env_steps}")


@dataclass(frozen=True)
class Measurement:
    """One measurement: ``candidate`` at ladder index ``rung``; ``value`` None = failed;
    ``decision``: 'promoted', 'stopped' (pruned), 'top' (the last rung), 'failed'."""

    candidate: str
    rung: int
    value: float | None
    env_steps: int
    decision: str


@dataclass
class ScheduleResult:
    """``pick``: the deployed candidate (None if nothing could be measured); ``pick_rung`` its
    highest rung and ``pick_value`` its value there; ``spent_env_steps`` the cost of every
    measurement made; ``stopped_by_budget``: whether the budget ended the schedule before every
    candidate had been seen."""

    pick: str | None
    pick_rung: int
    pick_value: float | None
    spent_env_steps: int
    stopped_by_budget: bool
    measurements: list[Measurement] = field(default_factory=list)

    def reached(self, rung: int) -> list[str]:
        """The candidates measured (successfully) at ladder index ``rung``, in order."""
        return [m.candidate for m in self.measurements if m.rung == rung and m.value is not None]


def _pick(measurements: Sequence[Measurement]) -> tuple[str | None, int, float | None]:
    ok = [m for m in measurements if m.value is not None]
    if not ok:
        return None, -1, None
    top = max(m.rung for m in ok)
    best: Measurement | None = None
    for m in ok:  # in measurement order: ties go to the earlier candidate
        if m.rung == top and (best is None or m.value > best.value):
            best = m
    assert best is not None
    return best.candidate, top, best.value


def run_asha(candidates: Sequence[str], rungs: Sequence[Rung],
             measure: Callable[[str, int], float | None], cfg: ScheduleConfig) -> ScheduleResult:
    """Run ASHA over ``candidates`` (in this order) up the ladder ``rungs`` (cheapest first).

    ``measure(candidate, k)`` trains and evaluates ``candidate`` at ``rungs[k]`` and returns its
    value (higher is better) or None when it failed; it is called at most once per (candidate,
    rung). Returns the :class:`ScheduleResult`; raises ValueError on an empty ladder or
    repeated candidates.
    """
    import optuna
    from optuna.pruners import SuccessiveHalvingPruner
    from optuna.trial import TrialState

    if not rungs:
        raise ValueError("run_asha: the ladder has no rungs")
    if len(set(candidates)) != len(candidates):
        raise ValueError("run_asha: repeated candidates")
    eta = int(cfg.reduction_factor)
    budget = None if cfg.budget_env_steps is None else int(cfg.budget_env_steps)
    optuna.logging.get_logger("optuna").setLevel(logging.WARNING)
    study = optuna.create_study(
        direction="maximize",
        pruner=SuccessiveHalvingPruner(min_resource=1, reduction_factor=eta,
                                       min_early_stopping_rate=0),
        sampler=optuna.samplers.RandomSampler(seed=0))  # nothing is sampled: candidates are given
    spent = 0
    out: list[Measurement] = []
    stopped = False
    last = len(rungs) - 1
    for cand in candidates:
        trial = study.ask()
        trial.set_user_attr("candidate", cand)
        state = TrialState.PRUNED
        value_told: float | None = None
        for k, rung in enumerate(rungs):
            cost = int(rung.env_steps)
            if budget is not None and spent + cost > budget:
                stopped = True
                break
            v = measure(cand, k)
            spent += cost
            if v is None:
                out.append(Measurement(cand, k, None, cost, "failed"))
                state = TrialState.FAIL
                break
            v = float(v)
            if k == last:
                out.append(Measurement(cand, k, v, cost, "top"))
                state, value_told = TrialState.COMPLETE, v
                break
            trial.report(v, step=eta ** k)
            if trial.should_prune():
                out.append(Measurement(cand, k, v, cost, "stopped"))
                break
            out.append(Measurement(cand, k, v, cost, "promoted"))
        if state == TrialState.COMPLETE:
            study.tell(trial, value_told, state=state)
        else:  # a pruned or failed trial has no final value
            study.tell(trial, state=state)
        if stopped:
            break
    pick, pick_rung, pick_value = _pick(out)
    return ScheduleResult(pick, pick_rung, pick_value, spent, stopped, out)
