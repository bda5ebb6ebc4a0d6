"""Genetic operators on :class:`~evonav.llm.offline.genome.Genome` (pure functions of a genome
and a ``random.Random``). Every operator edits the genome in place and returns the list of edits
it made, each a dict with ``op`` and the details, so a proposal can say exactly what changed:

``{"op": "reweight", "term", "param", "from", "to"}``, ``{"op": "add", "term", "params"}``,
``{"op": "remove", "term"}``, ``{"op": "swap", "from_term", "to_term"}``,
``{"op": "override", "from", "to"}``, ``{"op": "base_constants", "changes": [[line, old, new]]}``,
``{"op": "base_weight", "from", "to"}``, ``{"op": "remove_base"}``,
``{"op": "inherit", "term", "parent"}``.

The edits that react to feedback (metrics, a score) and the reflection note are in
:mod:`evonav.llm.offline.feedback`.
"""

from __future__ import annotations

import math
import random
import re
from dataclasses import dataclass, field
from typing import Any

from evonav.llm.offline.components import CATEGORIES, LIBRARY, active_library
from evonav.llm.offline.genome import Genome, emit
from evonav.llm.offline.transforms import BASE_FUNC, perturb_constants, round_sig

Edit = dict[str, Any]


def describe(edit: Edit) -> str:
    """One human-readable phrase for an edit."""
    op = edit["op"]
    if op == "reweight":
        return f"{edit['term']}.{edit['param']} {edit['from']:g} -> {edit['to']:g}"
    if op == "add":
        ps = ", ".join(f"{k}={v:g}" for k, v in sorted(edit["params"].items()))
        return f"added {edit['term']} ({ps})"
    if op == "remove":
        return f"removed {edit['term']}"
    if op == "swap":
        return f"replaced {edit['from_term']} by {edit['to_term']}"
    if op == "override":
        return f"terminal mode {'override' if edit['to'] else 'additive'}"
    if op == "base_constants":
        return "base constants " + ", ".join(f"{o:g}->{n:g}" for _, o, n in edit["changes"])
    if op == "base_weight":
        return f"base_w {edit['from']:g} -> {edit['to']:g}"
    if op == "remove_base":
        return "removed the embedded base reward"
    if op == "inherit":
        return f"{edit['term']} from parent {edit['parent']}"
    return str(edit)


# -- primitive edits -------------------------------------------------------------------------------

def _jitter(v: float, rng: random.Random, sigma: float) -> float:
    return v * math.exp(rng.gauss(0.0, sigma))


def set_param(g: Genome, term: str, param: str, value: float) -> Edit | None:
    """Set one hyperparameter (clipped to its range, 4 significant digits); None if unchanged."""
    spec = active_library().spec(term, param)
    old = g.terms[term][param]
    new = round_sig(spec.clip(value))
    if new == old:
        return None
    g.terms[term][param] = new
    return {"op": "reweight", "term": term, "param": param, "from": old, "to": new}


def reweight(g: Genome, rng: random.Random, *, term: str | None = None, param: str | None = None,
             sigma: float = 0.3) -> Edit | None:
    """Log-normal jitter of one hyperparameter (random term/param unless given)."""
    if not g.terms:
        return None
    term = term or rng.choice(g.ordered_terms())
    param = param or rng.choice(sorted(g.terms[term]))
    for _ in range(4):
        e = set_param(g, term, param, _jitter(g.terms[term][param], rng, sigma))
        if e is not None:
            return e
    return None


def scale(g: Genome, term: str, param: str, factor: float) -> Edit | None:
    """Multiply one hyperparameter by ``factor``."""
    return set_param(g, term, param, g.terms[term][param] * factor)


def add_term(g: Genome, rng: random.Random, *, term: str | None = None,
             category: str | None = None, sigma: float = 0.4) -> Edit | None:
    """Add a component of the active library not yet present (random, or of ``category``, or
    ``term``; None when the library lacks ``term``). Hyperparameters: log-normal jitter around
    the default, or log-uniform in the range for a library with ``random_init``."""
    lib = active_library()
    if term is None:
        pool = [n for n in (lib.by_category[category] if category else lib.components)
                if n not in g.terms]
        if not pool:
            return None
        term = rng.choice(sorted(pool))
    elif term in g.terms or term not in lib:
        return None
    comp = lib.components[term]
    if lib.random_init:
        params = {k: math.exp(rng.uniform(math.log(s.lo), math.log(s.hi)))
                  for k, s in comp.params.items()}
    else:
        params = {k: s.clip(_jitter(s.default, rng, sigma)) for k, s in comp.params.items()}
    g.add(term, params)
    return {"op": "add", "term": term, "params": dict(g.terms[term])}


def remove_term(g: Genome, rng: random.Random, *, term: str | None = None) -> Edit | None:
    """Remove a term; never leaves the genome without a non-terminal term or the base."""
    cands = [term] if term is not None else g.ordered_terms()
    rng.shuffle(cands)
    for t in cands:
        if t not in g.terms:
            continue
        rest = {k for k in g.terms if k != t}
        shaping = [k for k in rest if LIBRARY[k].category != "terminal"]
        if not shaping and g.base is None:
            continue
        del g.terms[t]
        return {"op": "remove", "term": t}
    return None


def swap_form(g: Genome, rng: random.Random) -> Edit | None:
    """Replace one term by another component of the same category (a different functional
    form), keeping the overall weight scale."""
    by_cat = active_library().by_category
    opts = [(t, alt) for t in g.ordered_terms() for alt in by_cat[LIBRARY[t].category]
            if alt not in g.terms]
    if not opts:
        return None
    t, alt = rng.choice(opts)
    del g.terms[t]
    add_term(g, rng, term=alt, sigma=0.2)
    return {"op": "swap", "from_term": t, "to_term": alt}


def toggle_override(g: Genome) -> Edit | None:
    """Switch between returning the terminal values alone and adding them to the shaping."""
    if not any(LIBRARY[t].terminal for t in g.terms):
        return None
    g.override = not g.override
    return {"op": "override", "from": not g.override, "to": g.override}


def perturb_base(g: Genome, rng: random.Random, sigma: float = 0.3) -> Edit | None:
    """AST rewrite of the numeric constants of the embedded base reward."""
    if g.base is None:
        return None
    new, changes = perturb_constants(g.base, rng, sigma=sigma, prob=0.5, only=BASE_FUNC)
    if not changes:
        return None
    g.base = new
    return {"op": "base_constants", "changes": [[c.line, c.old, c.new] for c in changes]}


def reweight_base(g: Genome, rng: random.Random, sigma: float = 0.3) -> Edit | None:
    if g.base is None:
        return None
    old = g.base_w
    g.base_w = round_sig(min(5.0, max(0.05, _jitter(old, rng, sigma))))
    return None if g.base_w == old else {"op": "base_weight", "from": old, "to": g.base_w}


def remove_base(g: Genome) -> Edit | None:
    if g.base is None or not any(LIBRARY[t].category != "terminal" for t in g.terms):
        return None
    g.base = None
    return {"op": "remove_base"}


def scale_category(g: Genome, category: str, factor: float) -> list[Edit]:
    """Multiply the weight ``w`` of every term of ``category``."""
    out = []
    for t in g.ordered_terms():
        if LIBRARY[t].category == category:
            e = scale(g, t, "w", factor)
            if e:
                out.append(e)
    return out


# -- whole genomes ---------------------------------------------------------------------------------

def random_genome(rng: random.Random) -> Genome:
    """A fresh genome: one or two progress terms, success and collision terms, one or two
    safety terms, zero to two efficiency terms, random hyperparameters, random terminal mode."""
    g = Genome(override=rng.random() < 0.6)
    by_cat = active_library().by_category
    for cat, lo, hi in (("progress", 1, 2), ("safety", 1, 2), ("efficiency", 0, 2)):
        names = sorted(by_cat[cat])
        for name in rng.sample(names, min(len(names), rng.randint(lo, hi))):
            add_term(g, rng, term=name, sigma=0.6)
    add_term(g, rng, term="success_bonus", sigma=0.5)
    add_term(g, rng, term="collision_penalty", sigma=0.5)
    if rng.random() < 0.3:
        add_term(g, rng, term="timeout_penalty", sigma=0.5)
    return g


@dataclass
class Hints:
    """Guidance parsed from a reflection note (see :func:`reflect`)."""

    prefer: list[str] = field(default_factory=list)
    avoid: list[str] = field(default_factory=list)
    increase: list[tuple[str, str]] = field(default_factory=list)
    decrease: list[tuple[str, str]] = field(default_factory=list)


_HINT = re.compile(r"^\s*[-*]?\s*(prefer|avoid|increase|decrease)\s*:\s*(.*)$",
                   re.IGNORECASE | re.MULTILINE)


def parse_hints(reflection: str) -> Hints:
    """Read ``prefer: a, b`` / ``avoid: c`` / ``increase: t.p`` / ``decrease: t.p`` lines.
    Unknown names are ignored, so any free-text reflection (e.g. an LLM's) is accepted."""
    h = Hints()
    for key, rest in _HINT.findall(reflection or ""):
        for item in (s.strip().strip(".`'\"") for s in rest.split(",")):
            key_l = key.lower()
            if key_l in ("prefer", "avoid") and item in active_library():
                getattr(h, key_l).append(item)
            elif key_l in ("increase", "decrease") and "." in item:
                t, p = item.split(".", 1)
                if t in LIBRARY and p in LIBRARY[t].params:
                    getattr(h, key_l).append((t, p))
    return h


def mutate_once(g: Genome, rng: random.Random, hints: Hints | None = None) -> list[Edit]:
    """One minimal edit (guided by ``hints`` half of the time); the emitted code always changes.

    Returns:
        The edit(s) made (one, or two when a removal had to be compensated).
    """
    before = emit(g)
    hints = hints or Hints()
    for _ in range(12):
        e: Edit | None = None
        if rng.random() < 0.5 and (hints.prefer or hints.avoid or hints.increase
                                   or hints.decrease):
            choice = rng.choice([k for k in ("prefer", "avoid", "increase", "decrease")
                                 if getattr(hints, k)])
            if choice == "prefer":
                e = add_term(g, rng, term=rng.choice(hints.prefer))
            elif choice == "avoid":
                e = remove_term(g, rng, term=rng.choice(hints.avoid))
            else:
                t, p = rng.choice(getattr(hints, choice))
                if t in g.terms:
                    f = math.exp(abs(rng.gauss(0.0, 0.3)))
                    e = scale(g, t, p, f if choice == "increase" else 1.0 / f)
        else:
            ops = ["reweight"] * 8 + ["add"] * 4 + ["remove"] * 3 + ["swap"] * 3 + ["override"]
            if g.base is not None:
                ops += ["base_constants"] * 4 + ["base_weight"] * 2 + ["remove_base"]
            op = rng.choice(ops)
            e = {"reweight": lambda: reweight(g, rng),
                 "add": lambda: add_term(g, rng),
                 "remove": lambda: remove_term(g, rng),
                 "swap": lambda: swap_form(g, rng),
                 "override": lambda: toggle_override(g),
                 "base_constants": lambda: perturb_base(g, rng),
                 "base_weight": lambda: reweight_base(g, rng),
                 "remove_base": lambda: remove_base(g)}[op]()
        if e is not None and emit(g) != before:
            return [e]
    e = add_term(g, rng) or reweight(g, rng, sigma=0.5)
    if e is None or emit(g) == before:  # pragma: no cover - library always offers something
        raise RuntimeError("mutation could not change the genome")
    return [e]


def crossover(a: Genome, b: Genome, rng: random.Random, *, a_id: str = "A", b_id: str = "B"
              ) -> tuple[Genome, list[Edit]]:
    """Child taking the safety and terminal terms of ``a`` and the progress and efficiency
    terms of ``b`` (``a`` should be the safer parent). Terms of a category that only one parent
    has are taken from it; the terminal mode comes from ``a``; the base from ``a`` else ``b``.
    When the child equals a parent, one extra mutation is applied."""
    child = Genome(override=a.override)
    edits: list[Edit] = []
    for cat in CATEGORIES:
        primary, secondary, pid, sid = ((a, b, a_id, b_id) if cat in ("safety", "terminal")
                                        else (b, a, b_id, a_id))
        src, sid_used = primary, pid
        if not any(LIBRARY[t].category == cat for t in primary.terms):
            src, sid_used = secondary, sid
        for t in src.ordered_terms():
            if LIBRARY[t].category == cat:
                child.terms[t] = dict(src.terms[t])
                edits.append({"op": "inherit", "term": t, "parent": sid_used})
    if a.base is not None or b.base is not None:
        src, sid_used = (a, a_id) if a.base is not None else (b, b_id)
        child.base, child.base_w = src.base, src.base_w
        edits.append({"op": "inherit", "term": "base", "parent": sid_used})
    if child.size() == 0 or not any(LIBRARY[t].category != "terminal" for t in child.terms) \
            and child.base is None:
        add_term(child, rng, category="progress")
    code = emit(child)
    if code in (emit(a), emit(b)):
        edits += mutate_once(child, rng)
    return child, edits
