"""Edit rules of the offline designer, one set per reward-design method, each reading only that
method's own feedback (parsed by :mod:`evonav.llm.offline.rd_feedback`).

Every rule edits a :class:`~evonav.llm.offline.genome.Genome` in place (terms and weights) and
reports what it read, which rule fired and why. Draws (the hyperparameters of an added term,
the diversifying edit) come from the ``random.Random`` passed in, so an answer is a function of
the conversation and the seed.

**Eureka** (its reward reflection: per-component values per tenth of training, task score):

* ``rewrite``: the task score never reaches 0.05: a fresh random reward (Eureka's guidance:
  success near zero, rewrite the whole function);
* ``dominant``: a component's mean magnitude is >= 10x the next largest: its weight x
  ``clip(5 * next / top, 0.3, 0.8)``;
* ``flat``: a shaping (non-terminal) component whose windows hardly change (range <= 5 % of its
  mean magnitude): removed when it never fired (all windows 0), else its weight x1.5;
* ``against_success``: over windows aligned with the task score (>= 4), the component whose
  values fall most as success rises (Pearson r <= -0.7): weight x0.7 (not safety or collision
  terms while the last window's CR >= 0.1).

At most one edit per rule and term. When no rule fires, the reflection's outcome-rates line is
used as before (:func:`~evonav.llm.offline.feedback.refine_metrics`).

**CARD** (process, trajectory and preference feedback):

* ``prefers_collision`` / ``prefers_timeout``: the failure that the reward scores highest
  (preference feedback), or a failure as the highest-return evaluation trajectory (process
  feedback), collided / timed out: collision penalty x1.5 (added if absent) and safety weights
  x1.2; or success bonus and timeout penalty x1.5 (added if absent) and progress weights x1.2;
* ``punishes_success``: the lowest-return evaluation trajectory succeeded: safety weights x0.8
  when it passed within 0.5 m of a person, else efficiency weights x0.8;
* ``failure_mode``: the trained policy's dominant failure in the rates line (>= 0.05), when not
  treated above: collisions -> safety weights x(1 + min(1, 2 CR)) and collision penalty x1.25;
  timeouts -> progress weights x(1 + min(1, 2 TR)) and time cost x1.5 (added if absent);
* ``polish``: nothing to fix: one hyperparameter jittered by 10 %.
"""

from __future__ import annotations

import random
from typing import Any, Sequence

import numpy as np

from evonav.llm.offline import feedback as fb_ops
from evonav.llm.offline import operators as ops
from evonav.llm.offline.components import LIBRARY
from evonav.llm.offline.genome import Genome
from evonav.llm.offline.rd_feedback import CardFeedback, EurekaReflection, Trajectory

Rule = dict[str, Any]


def _rule(name: str, why: str, term: str | None = None) -> Rule:
    return {"rule": name, "term": term, "why": why}


def _scale_cat(g: Genome, category: str, factor: float) -> list[ops.Edit]:
    return ops.scale_category(g, category, factor)


def _scale_or_add(g: Genome, rng: random.Random, term: str, factor: float) -> list[ops.Edit]:
    e = ops.scale(g, term, "w", factor) if term in g.terms else ops.add_term(g, rng, term=term)
    return [e] if e else []


# -- Eureka -----------------------------------------------------------------------------------------

def _pearson(a: Sequence[float], b: Sequence[float]) -> float | None:
    x, y = np.asarray(a, float), np.asarray(b, float)
    if len(x) != len(y) or len(x) < 4 or x.std() < 1e-12 or y.std() < 1e-12:
        return None
    return float(np.corrcoef(x, y)[0, 1])


def eureka_edits(g: Genome, fb: EurekaReflection, rng: random.Random
                 ) -> tuple[Genome, list[ops.Edit], list[Rule]]:
    """Apply the Eureka rules (module docstring) to ``g``; returns ``(genome, edits, rules)``.
    ``genome`` is a fresh one after ``rewrite``; ``rules`` is empty when the reflection holds
    no statistics of the genome's components (the caller then falls back)."""
    comps = {n: v for n, v in fb.components.items() if n in g.terms and v}
    if not comps:
        return g, [], []
    if fb.success and max(fb.success) < 0.05:
        fresh = ops.random_genome(rng)
        return fresh, [], [_rule("rewrite", f"task score max {max(fb.success):.3g} < 0.05: "
                                            "rewrite the reward as a whole")]
    edits: list[ops.Edit] = []
    rules: list[Rule] = []
    done: set[str] = set()
    mag = {n: float(np.mean(np.abs(v))) for n, v in comps.items()}
    order = sorted(mag, key=lambda n: (-mag[n], n))
    if len(order) >= 2 and mag[order[1]] > 0 and mag[order[0]] >= 10 * mag[order[1]]:
        top, nxt = order[0], order[1]
        f = max(0.3, min(0.8, 5 * mag[nxt] / mag[top]))
        e = ops.scale(g, top, "w", f)
        if e:
            edits.append(e)
            done.add(top)
            rules.append(_rule("dominant", f"{top} mean |value| {mag[top]:.3g} is "
                                           f"{mag[top] / mag[nxt]:.0f}x {nxt}'s: weight x{f:.2f}",
                               top))
    flat = []
    for n, v in comps.items():
        if n in done or LIBRARY[n].category == "terminal" or len(v) < 3:
            continue
        spread, m = max(v) - min(v), mag[n]
        if m < 1e-9:
            flat.append((0, 0.0, n))
        elif spread <= 0.05 * m:
            flat.append((1, spread / m, n))
    if flat:
        zero, rel, n = min(flat)
        if zero == 0:
            e = ops.remove_term(g, rng, term=n)
            why = f"{n} is 0 in every window (never fired): dropped"
        else:
            e = ops.scale(g, n, "w", 1.5)
            why = f"{n} hardly changes over training (range {rel:.1%} of its mean): weight x1.5"
        if e:
            edits.append(e)
            done.add(n)
            rules.append(_rule("flat", why, n))
    cr = fb.rates.get("CR", 0.0)
    corr = []
    for n, v in comps.items():
        r = _pearson(v, fb.success)
        if n in done or r is None or r > -0.7:
            continue
        if cr >= 0.1 and (LIBRARY[n].category == "safety" or n == "collision_penalty"):
            continue
        corr.append((r, n))
    if corr:
        r, n = min(corr)
        e = ops.scale(g, n, "w", 0.7)
        if e:
            edits.append(e)
            rules.append(_rule("against_success", f"{n} falls as success rises (r={r:.2f}): "
                                                  "weight x0.7", n))
    if not rules and {"SR", "CR", "TR"} <= set(fb.rates):
        es, diag = fb_ops.refine_metrics(g, fb.rates, rng)
        edits += es
        rules.append(_rule("rates", "no component statistic out of range; outcome rates: "
                                    + "; ".join(diag)))
    return g, edits, rules


def diversify(g: Genome, rng: random.Random, edits: Sequence[ops.Edit]) -> list[ops.Edit]:
    """One random edit (so the K samples of an Eureka request differ, as a model's do at
    temperature > 0) that leaves what the feedback rules changed alone: redrawn up to 12
    times when it would touch an edited hyperparameter, remove an added or edited term or
    bring back a removed one; else a 10 % reweight of an untouched term."""
    touched = {(e["term"], e.get("param")) for e in edits if e["op"] == "reweight"}
    kept = {e["term"] for e in edits if e["op"] in ("reweight", "add")}
    gone = {e["term"] for e in edits if e["op"] == "remove"}
    for _ in range(12):
        trial = g.copy()
        es = ops.mutate_once(trial, rng)
        bad = any((e["op"] == "reweight" and (e["term"], e["param"]) in touched)
                  or (e["op"] == "remove" and e["term"] in kept)
                  or (e["op"] == "swap" and e["from_term"] in kept)
                  or (e["op"] == "add" and e["term"] in gone)
                  or (e["op"] == "swap" and e["to_term"] in gone) for e in es)
        if not bad:
            g.terms, g.override = trial.terms, trial.override
            g.base, g.base_w = trial.base, trial.base_w
            return es
    free = [t for t in g.ordered_terms() if t not in kept]
    e = ops.reweight(g, rng, term=free[0], sigma=0.1) if free else None
    return [e] if e else []


# -- CARD -------------------------------------------------------------------------------------------

def _penalise(g: Genome, rng: random.Random, outcome: str) -> list[ops.Edit]:
    if outcome == "collision":
        return _scale_or_add(g, rng, "collision_penalty", 1.5) + _scale_cat(g, "safety", 1.2)
    return (_scale_or_add(g, rng, "success_bonus", 1.5)
            + _scale_or_add(g, rng, "timeout_penalty", 1.5) + _scale_cat(g, "progress", 1.2))


def _traj_note(t: Trajectory | None, label: str) -> str:
    if t is None:
        return f"no {label} trajectory"
    return (f"{label} ({t.outcome}, {t.score:.3g}): progress {t.progress:.2f} m, "
            f"closest gap {t.closest:.2f} m")


def card_edits(g: Genome, fb: CardFeedback, rng: random.Random
               ) -> tuple[list[ops.Edit], list[Rule]]:
    """Apply the CARD rules (module docstring) to ``g``; returns ``(edits, rules)``."""
    edits: list[ops.Edit] = []
    rules: list[Rule] = []
    treated: set[str] = set()
    if fb.kind == "preference":
        hi, lo = fb.high_failure, fb.low_success
        if hi is not None and hi.outcome in ("collision", "timeout"):
            edits += _penalise(g, rng, hi.outcome)
            acc = "n/a" if fb.accuracy is None else f"{fb.accuracy:.0%}"
            rules.append(_rule(f"prefers_{hi.outcome}",
                               f"TPE accuracy {acc}: the reward scores a {hi.outcome} above a "
                               f"success; {_traj_note(hi, 'failure')}; "
                               f"{_traj_note(lo, 'success')}"))
    else:
        best, worst = fb.best, fb.worst
        if best is not None and best.outcome in ("collision", "timeout"):
            edits += _penalise(g, rng, best.outcome)
            treated.add(best.outcome)
            rules.append(_rule(f"prefers_{best.outcome}",
                               f"the highest-return evaluation trajectory is a {best.outcome}: "
                               f"{_traj_note(best, 'highest')}"))
        if worst is not None and worst.outcome == "success":
            near = worst.closest < 0.5
            es = _scale_cat(g, "safety" if near else "efficiency", 0.8)
            if es:
                edits += es
                rules.append(_rule("punishes_success",
                                   f"the lowest-return trajectory succeeded "
                                   f"({_traj_note(worst, 'lowest')}): "
                                   f"{'safety' if near else 'efficiency'} weights x0.8"))
        cr, tr = fb.rates.get("CR", 0.0), fb.rates.get("TR", 0.0)
        mode = "collision" if cr >= tr else "timeout"
        rate = max(cr, tr)
        if rate >= 0.05 and mode not in treated:
            f = 1.0 + max(0.2, min(1.0, 2 * rate))
            if mode == "collision":
                es = (_scale_cat(g, "safety", f)
                      + _scale_or_add(g, rng, "collision_penalty", 1.25))
            else:
                es = _scale_cat(g, "progress", f) + _scale_or_add(g, rng, "time_cost", 1.5)
            edits += es
            rules.append(_rule("failure_mode", f"trained policy: CR={cr:.3f} TR={tr:.3f}, "
                                               f"mostly {mode}s: {mode} edits (x{f:.2f})"))
    if not edits:
        e = ops.reweight(g, rng, sigma=0.1) or ops.add_term(g, rng)
        edits += [e] if e else []
        rules.append(_rule("polish", "the feedback shows nothing to fix: one hyperparameter "
                                     "jittered by 10 %"))
    return edits, rules


__all__ = ["Rule", "eureka_edits", "card_edits", "diversify"]
