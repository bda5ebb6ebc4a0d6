"""Offline (model-free) answers for the reward-design baselines (Eureka, CARD).

Those loops talk to a chat model: a conversation goes in, answers holding a fenced Python block
come out. :class:`OfflineRewardDesigner` is a chat :class:`~evonav.llm.chat.Backend` that answers
such a conversation without a model, with the genetic-programming library of this package:

* the code it edits is the last fenced block of an ``assistant`` message that it can read back
  as a genome (its own earlier answer); without one it draws a fresh random genome;
* the edit follows the last ``user`` message, read with the method's own feedback (the
  method is told by the conversation's system prompt, :func:`~evonav.llm.offline.rd_feedback.
  method_of`): in an Eureka conversation the reward reflection's per-component statistics and
  task score; in a CARD conversation its process, trajectory and preference feedback (rules in
  :mod:`evonav.llm.offline.rd_rules`). Eureka's answers then get one random edit that leaves the
  rules' edits alone, so the K samples of a request differ;
* fallback (any other conversation, or feedback without those statistics): an outcome line
  ``SR=.. CR=.. TR=..`` drives :func:`~evonav.llm.offline.feedback.refine_metrics`, followed by
  one random :func:`~evonav.llm.offline.operators.mutate_once` edit; an execution error, or a
  conversation with no readable code, gives a fresh genome; otherwise one random edit;
* every answer says what it read and did: ``Changes:``, ``Feedback read:`` and ``Rules:`` lines
  and one ``Offline designer record: {json}`` line (:func:`edit_record`) before the code, so
  the transcript and the loops' iteration files keep it;
* sample ``i`` of a request uses draws seeded from (request digest, sample index), so the n
  samples of one request differ and a rerun gives the same answers.

The emitted module is the baselines' component form: ``compute_reward(inst, traj)`` returning
``(total, {component: value})``, one component per library term; its first line is a
``# evonav-rd-genome: {json}`` comment that lets a later turn read it back.
"""

from __future__ import annotations

import hashlib
import json
import random
import re
import time
from typing import Any

from evonav.llm.chat import CallStats, ChatRequest, Completion
from evonav.llm.offline import feedback as fb_ops
from evonav.llm.offline import operators as ops
from evonav.llm.offline import rd_feedback as rdf
from evonav.llm.offline import rd_rules
from evonav.llm.offline.components import LIBRARY, PRELUDE
from evonav.llm.offline.genome import Genome
from evonav.llm.offline.rd_rules import Rule
from evonav.llm.offline.transforms import HEADER_IMPORTS

#: Model name in record keys and usage tables (bump when the answers change: it is part of
#: every recorded request's key, so a changed designer never replays stale answers; rd-3 reads
#: each method's own feedback).
OFFLINE_RD_MODEL = "evonav-offline-rd-3"
RD_TAG = "# evonav-rd-genome: "
#: Prefix of the answer line holding the record of what was read and edited.
RECORD_TAG = "Offline designer record: "

_FENCE = re.compile(r"```(?:python|py)?[ \t]*\n(.*?)```", re.S)
_RATE = re.compile(r"\b(SR|CR|TR)\s*=\s*(-?\d+(?:\.\d+)?)")
_ERROR_WORDS = ("error", "exception", "traceback", "failed to run", "could not be run")


def emit_components(g: Genome) -> str:
    """The component-form module of ``g`` (no embedded base reward)."""
    if not g.terms:
        raise ValueError("cannot emit an empty genome")
    meta = json.dumps({"v": 1, "override": g.override,
                       "terms": {n: g.terms[n] for n in g.ordered_terms()}},
                      sort_keys=True, separators=(",", ":"))
    lines = [RD_TAG + meta, "# Reward from library components; returns (total, components):"]
    lines += [f"#   {n}: {LIBRARY[n].doc}" for n in g.ordered_terms()]
    lines += [*HEADER_IMPORTS, "", "", "def compute_reward(inst, traj):",
              "    # hyperparameters"]
    for n in g.ordered_terms():
        comp = LIBRARY[n]
        lines += [f"    {comp.var(p)} = {float(g.terms[n][p])!r}" for p in comp.params]
    lines += ["    # state", PRELUDE, "    terms = {}"]
    short = set()
    if g.override:
        for kind, sign in (("reached", ""), ("collided", "-")):
            for n in g.ordered_terms():
                comp = LIBRARY[n]
                if comp.terminal == kind:
                    lines += [f"    if {kind}:",
                              f"        terms[{n!r}] = float({sign}{comp.var('w')})",
                              f"        return terms[{n!r}], terms"]
                    short.add(n)
    for n in g.ordered_terms():
        if n in short:
            continue
        lines += [f"    # {n}", "    before = reward", LIBRARY[n].code,
                  f"    terms[{n!r}] = float(reward - before)"]
    lines += ["    return float(reward), terms", ""]
    return "\n".join(lines)


def parse_components(source: str) -> Genome | None:
    """The genome of a module :func:`emit_components` wrote, else None."""
    first = source.split("\n", 1)[0]
    if not first.startswith(RD_TAG):
        return None
    try:
        meta = json.loads(first[len(RD_TAG):])
        terms = {str(n): {str(k): float(v) for k, v in p.items()}
                 for n, p in dict(meta["terms"]).items()}
        if any(n not in LIBRARY or set(p) != set(LIBRARY[n].params) for n, p in terms.items()):
            return None
        g = Genome(terms=terms, override=bool(meta["override"]))
        return g if emit_components(g).strip() == source.strip() else None
    except (ValueError, KeyError, TypeError, AttributeError):
        return None


def _last_genome(messages: tuple[tuple[str, str], ...]) -> Genome | None:
    for role, text in reversed(messages):
        if role != "assistant":
            continue
        for block in reversed(_FENCE.findall(text)):
            g = parse_components(block)
            if g is not None:
                return g
    return None


def _fallback(g: Genome | None, last_user: str, rng: random.Random
              ) -> tuple[Genome, list[ops.Edit], list[Rule], str]:
    """The answer when no method feedback was read (the designer's behaviour before it read
    component statistics and trajectories): a fresh genome without a reward of ours or after an
    execution error; the outcome-rates line through ``refine_metrics`` plus one random edit;
    else one random edit. The last item names the feedback that was read."""
    rates = {k: float(v) for k, v in _RATE.findall(last_user)}
    low = last_user.lower()
    if g is None:
        why = "no reward of ours in the conversation: fresh random reward"
        return ops.random_genome(rng), [], [_why("fresh", why)], "none"
    if not rates and any(w in low for w in _ERROR_WORDS):
        why = "the last reward failed to run: fresh random reward"
        return ops.random_genome(rng), [], [_why("fresh", why)], "execution error"
    if {"SR", "CR", "TR"} <= set(rates):
        edits, diag = fb_ops.refine_metrics(g, rates, rng)
        # refine_metrics is nearly deterministic; one random edit makes the samples of a
        # request differ, as a model's samples at temperature > 0 do
        edits += ops.mutate_once(g, rng)
        return g, edits, [_why("rates", "; ".join(diag) or "outcome rates")], "outcome rates"
    edits = ops.mutate_once(g, rng)
    return g, edits, [_why("mutate", "no feedback read: one random edit")], "none"


def _why(rule: str, why: str) -> Rule:
    return {"rule": rule, "term": None, "why": why}


def _eureka_read(fb: rdf.EurekaReflection) -> dict[str, Any]:
    return {"components": sorted(fb.components),
            "windows": max((len(v) for v in fb.components.values()), default=0),
            "task_score_max": max(fb.success) if fb.success else None, "rates": fb.rates}


def _card_read(fb: rdf.CardFeedback) -> dict[str, Any]:
    if fb.kind == "preference":
        return {"kind": fb.kind, "accuracy": fb.accuracy, "n_success": fb.n_success,
                "n_failure": fb.n_failure,
                "highest_failure": fb.high_failure.outcome if fb.high_failure else None}
    return {"kind": fb.kind, "rates": fb.rates, "success_points": list(fb.success_points),
            "highest_return": fb.best.outcome if fb.best else None,
            "lowest_return": fb.worst.outcome if fb.worst else None}


def decide(messages: tuple[tuple[str, str], ...], rng: random.Random
           ) -> tuple[Genome, dict[str, Any]]:
    """The genome of one answer and its record: ``{"designer", "method", "feedback", "read",
    "rules", "edits"}`` (which method's conversation, which feedback was read and what it said,
    which rules fired and why, the edits made). Eureka conversations are edited from the
    component statistics of the reward reflection, CARD conversations from their trajectory,
    process and preference feedback (:mod:`evonav.llm.offline.rd_rules`); any other
    conversation, or feedback that holds none of those, takes :func:`_fallback`."""
    method = rdf.method_of(messages)
    g = _last_genome(messages)
    last_user = next((t for r, t in reversed(messages) if r == "user"), "")
    feedback, read = "none", {}
    edits: list[ops.Edit] = []
    rules: list[Rule] = []
    if g is not None and method == "eureka":
        fe = rdf.parse_eureka(last_user)
        if fe is not None:
            feedback, read = "component statistics", _eureka_read(fe)
            g, edits, rules = rd_rules.eureka_edits(g, fe, rng)
            if rules and rules[0]["rule"] != "rewrite":
                edits += rd_rules.diversify(g, rng, edits)
    elif g is not None and method == "card":
        fc = rdf.parse_card(last_user)
        if fc is not None:
            feedback = ("trajectory preference" if fc.kind == "preference"
                        else "process and trajectories")
            read = _card_read(fc)
            before = emit_components(g)
            edits, rules = rd_rules.card_edits(g, fc, rng)
            if emit_components(g) == before:
                edits += ops.mutate_once(g, rng)
    if not rules:
        g, edits, rules, feedback = _fallback(g, last_user, rng)
    return g, {"designer": OFFLINE_RD_MODEL, "method": method, "feedback": feedback,
               "read": read, "rules": rules, "edits": [ops.describe(e) for e in edits]}


def answer(messages: tuple[tuple[str, str], ...], rng: random.Random) -> tuple[str, str]:
    """``(answer text, what was done)`` for one sample of a conversation. The text holds the
    record of :func:`decide` (readable lines and one ``Offline designer record: {json}``
    line, see :func:`edit_record`) before the code block."""
    g, rec = decide(messages, rng)
    why = "; ".join([*(f"{r['rule']}: {r['why']}" for r in rec["rules"]), *rec["edits"]])
    rule_line = "; ".join(f"{r['rule']} ({r['why']})" for r in rec["rules"])
    code = emit_components(g)
    text = (f"Changes: {'; '.join(rec['edits']) or 'new reward'}.\n"
            f"Feedback read: {rec['feedback']} ({rec['method'] or 'unknown method'}).\n"
            f"Rules: {rule_line}.\n"
            f"{RECORD_TAG}{json.dumps(rec, sort_keys=True, separators=(',', ':'))}\n\n"
            f"```python\n{code}```\n")
    return text, why


def edit_record(text: str) -> dict[str, Any] | None:
    """The record an offline answer carries (:func:`decide`), or None for any other text."""
    for line in text.splitlines():
        if line.startswith(RECORD_TAG):
            try:
                rec = json.loads(line[len(RECORD_TAG):])
            except ValueError:
                return None
            return rec if isinstance(rec, dict) else None
    return None


class OfflineRewardDesigner:
    """Chat backend answering reward-design conversations offline (see the module docstring)."""

    name = "offline"
    model = OFFLINE_RD_MODEL

    def __init__(self, seed: int = 0) -> None:
        self.seed = int(seed)

    def complete(self, request: ChatRequest, n: int = 1) -> tuple[list[Completion], CallStats]:
        t0 = time.perf_counter()
        digest = request.digest(self.name)
        out = []
        for i in range(n):
            h = hashlib.sha256(f"{self.seed}|{digest}|{i}".encode()).digest()
            text, _ = answer(request.messages, random.Random(int.from_bytes(h[:8], "little")))
            out.append(Completion(text=text, finish_reason="stop", sample_index=i))
        dt = time.perf_counter() - t0
        if out:
            out[0].latency_s = dt
        return out, CallStats(http_calls=0, latency_s=dt)


__all__ = ["OFFLINE_RD_MODEL", "RECORD_TAG", "OfflineRewardDesigner", "emit_components",
           "parse_components", "answer", "decide", "edit_record"]
