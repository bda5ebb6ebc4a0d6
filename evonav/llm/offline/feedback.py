"""Feedback-driven edits of the offline proposer: react to a candidate's measured metrics
(Stage II/III, :func:`refine_metrics`) or its Stage I score (:func:`refine_score`), and write the
reflection note over a ranked generation (:func:`reflect`) with its long-term memory.

Like :mod:`evonav.llm.offline.operators` (whose primitive edits these compose), every function is
a pure function of a genome and a ``random.Random`` that edits the genome in place and returns
the edits it made.
"""

from __future__ import annotations

import json
import math
import random
from typing import Any, Mapping, Sequence

from evonav.llm.offline.components import CATEGORIES, LIBRARY, active_library
from evonav.llm.offline.genome import Genome
from evonav.llm.offline.operators import (Edit, add_term, mutate_once, perturb_base, reweight,
                                          scale, scale_category, swap_form)


# -- feedback-driven refinement --------------------------------------------------------------------

def normalise_metrics(metrics: Mapping[str, float]) -> dict[str, float]:
    """Rates as fractions: SR/CR/TR given in percent (any > 1) are divided by 100, and so is
    ITR when > 1. Non-numeric values are dropped."""
    m: dict[str, float] = {}
    for k, v in metrics.items():
        try:
            m[k] = float(v)
        except (TypeError, ValueError):
            continue
    if any(m.get(k, 0.0) > 1.0 for k in ("SR", "CR", "TR")):
        for k in ("SR", "CR", "TR"):
            if k in m:
                m[k] /= 100.0
    if m.get("ITR", 0.0) > 1.0:
        m["ITR"] /= 100.0
    return m


def _strengthen(g: Genome, rng: random.Random, category: str, factor: float,
                fallback_term: str) -> list[Edit]:
    edits = scale_category(g, category, factor)
    if not edits:
        if fallback_term not in active_library():
            e = add_term(g, rng, category=category)
        else:
            e = add_term(g, rng, term=fallback_term) if fallback_term not in g.terms else None
        if e:
            edits.append(e)
    return edits


def _focus_edits(g: Genome, rng: random.Random, focus: str) -> list[Edit]:
    f = (focus or "").lower()
    edits: list[Edit] = []
    for words, term in ((("smooth", "jerk", "oscillat"), "smoothness"),
                        (("path", "detour", "wander"), "path_deviation"),
                        (("slow", "time", "stall"), "time_cost"),
                        (("intrusion", "predicted"), "intrusion")):
        if any(w in f for w in words):
            e = (scale(g, term, "w", 1.4) if term in g.terms else add_term(g, rng, term=term))
            if e:
                edits.append(e)
    return edits


def refine_metrics(g: Genome, metrics: Mapping[str, float], rng: random.Random, focus: str = ""
                   ) -> tuple[list[Edit], list[str]]:
    """React to Stage II/III metrics. Problems, by severity (the two worst are treated):

    * collisions (CR >= 0.05): safety weights x(1 + min(1, 2 CR)), collision penalty x1.25
      (added if absent; a safety term is added when there is none);
    * timeouts (TR >= 0.05): progress weights x(1 + min(1, 2 TR)), time cost added or x1.5,
      and safety weights x0.85 when TR > CR;
    * intrusions (ITR >= 0.05): intrusion weight x1.3 and radius x1.1 (added if absent);
    * small social distance (SD < 0.35 m): safety margins / scales x1.15.

    With no problem the candidate is polished (one hyperparameter jittered by 10 %).
    Words in the focus note (smooth, path, time, intrusion) add or strengthen those terms.

    Returns:
        ``(edits, diagnoses)``.
    """
    m = normalise_metrics(metrics)
    cr, tr, itr, sd = m.get("CR", 0.0), m.get("TR", 0.0), m.get("ITR", 0.0), m.get("SD")
    problems = []
    if cr >= 0.05:
        problems.append((cr, "collisions"))
    if tr >= 0.05:
        problems.append((tr, "timeouts"))
    if itr >= 0.05:
        problems.append((itr * 0.8, "intrusions"))
    if sd is not None and sd < 0.35:
        problems.append(((0.35 - sd), "social distance"))
    problems.sort(key=lambda p: -p[0])
    edits: list[Edit] = []
    diag: list[str] = []
    for sev, name in problems[:2]:
        if name == "collisions":
            diag.append(f"CR={cr:.3f} high: strengthen safety")
            edits += _strengthen(g, rng, "safety", 1.0 + max(0.2, min(1.0, 2 * cr)), "safety_exp")
            e = (scale(g, "collision_penalty", "w", 1.25) if "collision_penalty" in g.terms
                 else add_term(g, rng, term="collision_penalty"))
            if e:
                edits.append(e)
        elif name == "timeouts":
            diag.append(f"TR={tr:.3f} high: strengthen progress and time cost")
            edits += _strengthen(g, rng, "progress", 1.0 + max(0.2, min(1.0, 2 * tr)),
                                 "goal_progress")
            e = (scale(g, "time_cost", "w", 1.5) if "time_cost" in g.terms
                 else add_term(g, rng, term="time_cost"))
            if e:
                edits.append(e)
            if tr > cr:
                edits += scale_category(g, "safety", 0.85)
        elif name == "intrusions":
            diag.append(f"ITR={itr:.3f} high: penalise predicted intrusions more")
            if "intrusion" in g.terms:
                edits += [e for e in (scale(g, "intrusion", "w", 1.3),
                                      scale(g, "intrusion", "radius", 1.1)) if e]
            else:
                e = add_term(g, rng, term="intrusion")
                if e:
                    edits.append(e)
        else:
            diag.append(f"SD={sd:.3f} m small: widen safety margins")
            for t in g.ordered_terms():
                for p in ("margin", "scale", "radius"):
                    if LIBRARY[t].category == "safety" and p in g.terms[t]:
                        e = scale(g, t, p, 1.15)
                        if e:
                            edits.append(e)
            if not edits:
                e = add_term(g, rng, term="safety_linear")
                if e:
                    edits.append(e)
    edits += _focus_edits(g, rng, focus)
    if not edits:
        diag.append("no metric out of range: polish one hyperparameter")
        e = reweight(g, rng, sigma=0.1) or add_term(g, rng)
        if e:
            edits.append(e)
    return edits, diag


def refine_score(g: Genome, score: float, best: float | None, rng: random.Random,
                 focus: str = "") -> tuple[list[Edit], list[str]]:
    """React to a Stage I score (higher is better, about [-1, 1]).

    Far from good (score < 0.2, or more than 0.2 below the best so far): a structural edit —
    add a component of a category the genome lacks (progress, terminal, safety, efficiency in
    that order), else swap one term's form — plus one reweight. Otherwise: jitter one or two
    hyperparameters with a step ``sigma = 0.05 + 0.25 (1 - score) / 2`` that shrinks as the score
    improves. Focus-note words act as in :func:`refine_metrics`.
    """
    s = max(-1.0, min(1.0, float(score)))
    gap = (best - s) if best is not None else 0.0
    edits: list[Edit] = []
    diag: list[str] = []
    if s < 0.2 or gap > 0.2:
        diag.append(f"score {s:.3f} (best {best if best is not None else 'n/a'}): structural edit")
        present = {LIBRARY[t].category for t in g.terms}
        missing = [c for c in CATEGORIES if c not in present]
        e = None
        if missing:
            e = (add_term(g, rng, term=rng.choice(["success_bonus", "collision_penalty"]))
                 if missing[0] == "terminal" else add_term(g, rng, category=missing[0]))
        if e is None:
            e = swap_form(g, rng) or add_term(g, rng)
        if e:
            edits.append(e)
        e = reweight(g, rng, sigma=0.3)
        if e:
            edits.append(e)
    else:
        sigma = 0.05 + 0.25 * (1.0 - s) / 2.0
        diag.append(f"score {s:.3f}: local tuning with step {sigma:.3f}")
        for _ in range(rng.randint(1, 2)):
            e = reweight(g, rng, sigma=sigma) or perturb_base(g, rng, sigma=sigma)
            if e:
                edits.append(e)
    edits += _focus_edits(g, rng, focus)
    if not edits:
        edits += mutate_once(g, rng)
    return edits, diag


# -- reflection ------------------------------------------------------------------------------------

MEMORY_TAG = "memory: "


def _read_memory(note: str) -> dict[str, Any]:
    """The long-term tally carried in a previous offline note (``memory: {json}`` line)."""
    for line in (note or "").splitlines():
        if line.startswith(MEMORY_TAG):
            try:
                d = json.loads(line[len(MEMORY_TAG):])
                return {"generations": int(d.get("generations", 0)),
                        "tally": {str(k): float(v) for k, v in dict(d.get("tally", {})).items()
                                  if k in LIBRARY}}
            except (ValueError, TypeError, AttributeError):
                break
    return {"generations": 0, "tally": {}}


def reflect(ranked: Sequence[tuple[str, Genome | None, str]], memory: str = "") -> str:
    """A reflection note from candidates ordered best first: ``(id, genome or None, perf text)``.

    Compares how often each component occurs in the better half versus the worse half and how
    the shared hyperparameters differ, and writes parseable guidance lines (see
    :func:`~evonav.llm.offline.operators.parse_hints`). Long-term memory: ``memory`` is the
    previous note; its tally (per component, the sum over generations of top-half minus
    bottom-half frequency) is updated with this generation's differences and carried on in a
    ``memory: {json}`` line, and components that kept helping (or hurting) over the generations
    join the guidance even when this generation does not show them."""
    n = len(ranked)
    if n == 0:
        return memory
    half = (n + 1) // 2
    top, bottom = ranked[:half], ranked[half:]

    def freq(group: Sequence[tuple[str, Genome | None, str]], name: str) -> float:
        gs = [g for _, g, _ in group if g is not None]
        return sum(name in g.terms for g in gs) / len(gs) if gs else 0.0

    lines = [f"Offline reflection over {n} candidates; best {ranked[0][0]} ({ranked[0][2]}), "
             f"worst {ranked[-1][0]} ({ranked[-1][2]})."]
    prefer, avoid, inc, dec = [], [], [], []
    if bottom:
        diffs = sorted(((freq(top, t) - freq(bottom, t), t) for t in LIBRARY), reverse=True)
        prefer = [t for d, t in diffs if d >= 0.25][:3]
        avoid = [t for d, t in reversed(diffs) if d <= -0.25][:2]
        for t in LIBRARY:
            for p in LIBRARY[t].params:
                tv = [g.terms[t][p] for _, g, _ in top if g is not None and t in g.terms]
                bv = [g.terms[t][p] for _, g, _ in bottom if g is not None and t in g.terms]
                if tv and bv:
                    r = (sum(math.log(v) for v in tv) / len(tv)
                         - sum(math.log(v) for v in bv) / len(bv))
                    if r > math.log(1.2):
                        inc.append((r, f"{t}.{p}"))
                    elif r < -math.log(1.2):
                        dec.append((r, f"{t}.{p}"))
    inc_s = [x for _, x in sorted(inc, reverse=True)[:2]]
    dec_s = [x for _, x in sorted(dec)[:2]]
    mem = _read_memory(memory)
    tally = dict(mem["tally"])
    if bottom:
        for d, t in diffs:
            if abs(d) > 1e-9:
                tally[t] = round(tally.get(t, 0.0) + d, 4)
    gens = mem["generations"] + 1
    kept_good = [t for t, v in sorted(tally.items(), key=lambda kv: -kv[1]) if v >= 0.5][:3]
    kept_bad = [t for t, v in sorted(tally.items(), key=lambda kv: kv[1]) if v <= -0.5][:2]
    if prefer:
        lines.append("Components more common among the better half: " + ", ".join(prefer) + ".")
    if avoid:
        lines.append("Components more common among the worse half: " + ", ".join(avoid) + ".")
    if not (prefer or avoid or inc_s or dec_s):
        lines.append("No component separates the halves; explore new terms and weights.")
    prefer = prefer + [t for t in kept_good if t not in prefer and t not in avoid]
    avoid = avoid + [t for t in kept_bad if t not in avoid and t not in prefer]
    if gens > 1:
        lines.append(f"Long-term ({gens} generations): kept helping: "
                     f"{', '.join(kept_good) or 'none'}; kept hurting: {', '.join(kept_bad) or 'none'}.")
    lines += [f"prefer: {', '.join(prefer)}" if prefer else "",
              f"avoid: {', '.join(avoid)}" if avoid else "",
              f"increase: {', '.join(inc_s)}" if inc_s else "",
              f"decrease: {', '.join(dec_s)}" if dec_s else "",
              MEMORY_TAG + json.dumps({"generations": gens, "tally": tally}, sort_keys=True)]
    return "\n".join(x for x in lines if x)
