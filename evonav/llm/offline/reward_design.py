"""Offline (model-free) answers for the reward-design baselines (Eureka, CARD).

Those loops talk to a chat model: a conversation goes in, answers holding a fenced Python block
come out. :class:`OfflineRewardDesigner` is a chat :class:`~evonav.llm.chat.Backend` that answers
such a conversation without a model, with the genetic-programming library of this package:

* the code it edits is the last fenced block of an ``assistant`` message that it can read back
  as a genome (its own earlier answer); without one it draws a fresh random genome;
* the edit follows the last ``user`` message: an outcome line ``SR=.. CR=.. TR=..`` (the loops
  put one in their feedback) drives :func:`~evonav.llm.offline.feedback.refine_metrics`,
  followed by one random :func:`~evonav.llm.offline.operators.mutate_once` edit (so the K
  samples of one Eureka request differ: refine_metrics alone is nearly deterministic); an
  execution error, or a conversation with no readable code, gives a fresh genome; otherwise one
  :func:`~evonav.llm.offline.operators.mutate_once` edit;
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

from evonav.llm.chat import CallStats, ChatRequest, Completion
from evonav.llm.offline import feedback as fb_ops
from evonav.llm.offline import operators as ops
from evonav.llm.offline.components import LIBRARY, PRELUDE
from evonav.llm.offline.genome import Genome
from evonav.llm.offline.transforms import HEADER_IMPORTS

#: Model name in record keys and usage tables (bump when the answers change).
OFFLINE_RD_MODEL = "evonav-offline-rd-2"
RD_TAG = "# evonav-rd-genome: "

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


def answer(messages: tuple[tuple[str, str], ...], rng: random.Random) -> tuple[str, str]:
    """``(answer text, what was done)`` for one sample of a conversation."""
    g = _last_genome(messages)
    last_user = next((t for r, t in reversed(messages) if r == "user"), "")
    rates = {k: float(v) for k, v in _RATE.findall(last_user)}
    low = last_user.lower()
    if g is None or (not rates and any(w in low for w in _ERROR_WORDS)):
        g, why = ops.random_genome(rng), "fresh random reward"
    elif {"SR", "CR", "TR"} <= set(rates):
        edits, diag = fb_ops.refine_metrics(g, rates, rng)
        # refine_metrics is nearly deterministic; one random edit makes the samples of a
        # request differ, as a model's samples at temperature > 0 do
        edits += ops.mutate_once(g, rng)
        why = "; ".join([*diag, *(ops.describe(e) for e in edits)])
    else:
        why = "; ".join(ops.describe(e) for e in ops.mutate_once(g, rng))
    code = emit_components(g)
    return f"Changes: {why}.\n\n```python\n{code}```\n", why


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


__all__ = ["OFFLINE_RD_MODEL", "OfflineRewardDesigner", "emit_components", "parse_components",
           "answer"]
