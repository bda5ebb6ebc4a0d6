"""The offline (model-free) proposer: genetic programming over reward components.

:class:`OfflineProposer` implements every :class:`~evonav.llm.base.Proposer` operation with the
genome operators of :mod:`evonav.llm.offline.operators` and the feedback edits of
:mod:`evonav.llm.offline.feedback`. It is deterministic: each operation's
random draws come from a seed mixed from the proposer seed, the call's ``context.seed`` (or a
call counter when the search gives none), the operation name and the content of its inputs.

Like the LLM proposer it goes through a :class:`~evonav.llm.record.RecordedBackend`: every
operation is one "exchange" whose request is the canonical JSON of the operation's inputs and
whose answer is the JSON of its result (code, notes, edits). So an offline run has a transcript
too, the usage ledger counts its calls (zero tokens), and ``replay`` mode returns the recorded
results (detecting drift: if the code changed, the inputs change and the replay misses loudly).
"""

from __future__ import annotations

import hashlib
import json
import random
import threading
import time
from typing import Any, Callable, Mapping, Sequence

from evonav.llm.base import (CandidateView, Feedback, OpContext, Proposal, Ranking,
                             fallback_order)
from evonav.llm.chat import CallStats, ChatRequest, Completion
from evonav.llm.checking import CheckResult
from evonav.llm.offline import feedback as fb_ops
from evonav.llm.offline import operators as ops
from evonav.llm.offline.components import get_library, use_library
from evonav.llm.offline.genome import FUNC_NAME, Genome, digest, emit, genome_of, parse_genome
from evonav.llm.offline.transforms import TransformError
from evonav.llm.record import ExchangeStore, RecordedBackend
from evonav.llm.usage import UsageLedger

#: Model name of the offline engine in record keys and usage tables (bump on behaviour change).
OFFLINE_MODEL = "evonav-offline-gp-1"


def _mix(*parts: Any) -> int:
    h = hashlib.sha256("|".join(map(str, parts)).encode()).digest()
    return int.from_bytes(h[:8], "little")


def _perf(c: Mapping[str, Any]) -> dict[str, float]:
    if c.get("failure"):
        return {}
    d = dict(c.get("metrics") or {})
    if c.get("score") is not None:
        d["score"] = c["score"]
    return d


def _perf_text(c: Mapping[str, Any]) -> str:
    return CandidateView(id=c["id"], source=c["source"], score=c.get("score"),
                         metrics=c.get("metrics"), failure=c.get("failure")).performance_text()


class OfflineEngine:
    """The "backend" that computes offline operations; the request's single user message is the
    JSON payload ``{"op": ..., "seed": ..., "call": ..., <inputs>}``, the answer is JSON."""

    name = "offline"
    model = OFFLINE_MODEL

    def __init__(self, checker: Callable[[str, str], CheckResult] | None = None,
                 max_draws: int = 5, library: str = "expert") -> None:
        self.checker = checker
        self.max_draws = max_draws
        self.library = get_library(library)

    def complete(self, request: ChatRequest, n: int = 1) -> tuple[list[Completion], CallStats]:
        t0 = time.perf_counter()
        payload = json.loads(request.messages[-1][1])
        result = self.run(payload)
        text = json.dumps(result, sort_keys=True, ensure_ascii=False)
        dt = time.perf_counter() - t0
        comps = [Completion(text=text, finish_reason="stop", sample_index=i,
                            latency_s=dt if i == 0 else 0.0) for i in range(n)]
        return comps, CallStats(http_calls=0, latency_s=dt)

    # -- dispatch ---------------------------------------------------------------------------------
    def run(self, p: Mapping[str, Any]) -> Any:
        op = p["op"]
        fn = getattr(self, f"_op_{op}", None)
        if fn is None:
            raise ValueError(f"unknown offline operation {op!r}")
        with use_library(p.get("library", "expert")):
            return fn(p)

    def _rng(self, p: Mapping[str, Any], *extra: Any) -> random.Random:
        blob = json.dumps(p, sort_keys=True)
        return random.Random(_mix(p["seed"], p["call"], p["op"], hashlib.sha256(
            blob.encode()).hexdigest(), *extra))

    def _finish(self, g: Genome, edits: list[ops.Edit], diag: list[str] | None = None,
                parsed: bool = True) -> dict[str, Any]:
        src = emit(g)
        notes = "; ".join([*(diag or []), *(ops.describe(e) for e in edits)])
        return {"source": src, "edits": edits, "notes": notes, "genome": g.to_json(),
                "parent_parsed": parsed}

    def _valid(self, src: str) -> str | None:
        if self.checker is None:
            return None
        res = self.checker(src, FUNC_NAME)
        return res.error

    def _retry(self, p: Mapping[str, Any], make: Callable[[random.Random], dict[str, Any]]
               ) -> dict[str, Any]:
        """Run ``make`` with fresh draws until the result passes the checker (if any)."""
        failures: list[str] = []
        out: dict[str, Any] = {}
        for k in range(self.max_draws):
            out = make(self._rng(p, "draw", k))
            err = self._valid(out["source"])
            if err is None:
                break
            failures.append(err)
        out["failures"] = failures
        out["attempts"] = len(failures) + (1 if len(failures) < self.max_draws else 0)
        out["valid"] = len(failures) < self.max_draws
        return out

    # -- operations ---------------------------------------------------------------------------------
    def _op_initial(self, p: Mapping[str, Any]) -> list[dict[str, Any]]:
        seed_g, parsed = genome_of(p["seed_source"], p.get("func_name", FUNC_NAME))
        out: list[dict[str, Any]] = []
        seen: set[str] = set()
        for i in range(int(p["n"])):
            def make(rng: random.Random, i: int = i) -> dict[str, Any]:
                for _ in range(30):
                    g = seed_g.copy()
                    edits: list[ops.Edit] = []
                    if i == 0:
                        # the closest variant: the seed with its constants perturbed
                        e = (ops.perturb_base(g, rng, sigma=0.2) if g.base is not None
                             else ops.reweight(g, rng, sigma=0.2))
                        edits += [e] if e else ops.mutate_once(g, rng)
                    else:
                        for _ in range(rng.randint(1, 3)):
                            e = ops.add_term(g, rng)
                            if e:
                                edits.append(e)
                        if g.base is not None and rng.random() < 0.5:
                            e = ops.perturb_base(g, rng, sigma=0.3)
                            if e:
                                edits.append(e)
                        for t in g.ordered_terms():
                            if rng.random() < 0.3:
                                e = ops.reweight(g, rng, term=t, sigma=0.3)
                                if e:
                                    edits.append(e)
                        if rng.random() < 0.15:
                            e = ops.toggle_override(g)
                            if e:
                                edits.append(e)
                    src = emit(g)
                    if src not in seen:
                        break
                seen.add(src)
                return self._finish(g, edits, [f"variant {i} of the seed"], parsed)
            out.append(self._retry(p, make))
        return out

    def _op_mutation(self, p: Mapping[str, Any]) -> dict[str, Any]:
        g0, parsed = genome_of(p["parent"]["source"], p["parent"].get("func_name", FUNC_NAME))
        hints = ops.parse_hints(p.get("reflection", ""))

        def make(rng: random.Random) -> dict[str, Any]:
            g = g0.copy()
            return self._finish(g, ops.mutate_once(g, rng, hints), None, parsed)
        return self._retry(p, make)

    def _op_crossover(self, p: Mapping[str, Any]) -> dict[str, Any]:
        a, b = p["a"], p["b"]
        ga, pa = genome_of(a["source"], a.get("func_name", FUNC_NAME))
        gb, pb = genome_of(b["source"], b.get("func_name", FUNC_NAME))
        # the safer parent provides safety/terminal terms: fewer collisions, else higher score
        ma, mb = fb_ops.normalise_metrics(_perf(a)), fb_ops.normalise_metrics(_perf(b))
        if "CR" in ma and "CR" in mb:
            swap = mb["CR"] < ma["CR"]
        else:
            swap = mb.get("score", float("-inf")) > ma.get("score", float("-inf"))
        (sa, sga), (sb, sgb) = ((b, gb), (a, ga)) if swap else ((a, ga), (b, gb))

        def make(rng: random.Random) -> dict[str, Any]:
            child, edits = ops.crossover(sga.copy(), sgb.copy(), rng, a_id=sa["id"],
                                         b_id=sb["id"])
            diag = [f"safety/terminal terms from {sa['id']}, progress/efficiency from {sb['id']}"]
            return self._finish(child, edits, diag, pa and pb)
        return self._retry(p, make)

    def _op_restart(self, p: Mapping[str, Any]) -> dict[str, Any]:
        def make(rng: random.Random) -> dict[str, Any]:
            g = ops.random_genome(rng)
            edits = [{"op": "add", "term": t, "params": dict(g.terms[t])}
                     for t in g.ordered_terms()]
            return self._finish(g, edits, ["random restart"])
        return self._retry(p, make)

    def _op_refine(self, p: Mapping[str, Any]) -> dict[str, Any]:
        c, fb = p["cand"], p["feedback"]
        g0, parsed = genome_of(c["source"], c.get("func_name", FUNC_NAME))

        def make(rng: random.Random) -> dict[str, Any]:
            g = g0.copy()
            before = emit(g)
            if fb.get("error") and not fb.get("metrics"):
                edits = ops.mutate_once(g, rng)
                diag = [f"the last training failed ({str(fb['error'])[:120]}): structural edit"]
            elif fb.get("metrics"):
                edits, diag = fb_ops.refine_metrics(g, fb["metrics"], rng, fb.get("focus", ""))
            else:
                edits, diag = fb_ops.refine_score(g, fb["score"], fb.get("best_score"), rng,
                                               fb.get("focus", ""))
            if emit(g) == before:
                edits += ops.mutate_once(g, rng)
            return self._finish(g, edits, diag, parsed)
        return self._retry(p, make)

    def _op_reflect(self, p: Mapping[str, Any]) -> dict[str, Any]:
        pop = p["population"]
        order = fallback_order([c["id"] for c in pop], [_perf(c) for c in pop])
        by_id = {c["id"]: c for c in pop}
        ranked = [(cid, parse_genome(by_id[cid]["source"]) if not by_id[cid].get("failure")
                   else None, _perf_text(by_id[cid])) for cid in order]
        return {"note": fb_ops.reflect(ranked, p.get("memory", ""))}

    def _op_rank(self, p: Mapping[str, Any]) -> dict[str, Any]:
        return {"order": list(fallback_order(p["ids"], p["metrics"]))}


class OfflineProposer:
    """Model-free genetic-programming proposer (see module docstring).

    Args:
        seed: base seed of all random draws.
        library: ``expert`` (CrowdNav++'s terms and constants, terms modelled on the paper's
            evolved rewards; name ``offline-expert``) or ``neutral`` (generic terms, own ranges,
            random initial hyperparameters; name ``offline-neutral``), see
            :mod:`evonav.llm.offline.components`.
        store: exchange store for the transcript / replay, or None.
        ledger: usage ledger (fresh if None).
        checker: optional ``(code, func_name) -> CheckResult`` (e.g.
            :func:`evonav.llm.checking.make_checker`); a result failing it is redrawn up to
            ``max_draws`` times. None: no check (the components are valid by construction).
        max_draws: draws per proposal when a checker rejects results.
    """

    def __init__(self, seed: int = 0, store: ExchangeStore | None = None,
                 ledger: UsageLedger | None = None,
                 checker: Callable[[str, str], CheckResult] | None = None,
                 max_draws: int = 5, library: str = "expert") -> None:
        self.seed = int(seed)
        self.library = get_library(library).name
        self.name = f"offline-{self.library}"
        self.ledger = ledger if ledger is not None else UsageLedger()
        self.engine = OfflineEngine(checker, max_draws, self.library)
        inner = None if store is not None and store.mode == "replay" else self.engine
        self.backend = RecordedBackend(store, inner, self.ledger, name=OfflineEngine.name,
                                       model=OFFLINE_MODEL)
        self._counter = 0
        self._lock = threading.Lock()

    # -- plumbing --------------------------------------------------------------------------------
    def _call(self, op: str, inputs: dict[str, Any], context: OpContext) -> Any:
        if context.seed is not None:
            call: Any = int(context.seed)
        else:
            with self._lock:
                self._counter += 1
                call = f"n{self._counter}"
        payload = {"op": op, "seed": self.seed, "call": call, **inputs}
        if self.library != "expert":  # expert payloads stay as before (recorded transcripts)
            payload["library"] = self.library
        req = ChatRequest.of([("user", json.dumps(payload, sort_keys=True, ensure_ascii=False))],
                             OFFLINE_MODEL)
        (c,), _ = self.backend.complete(req, 1, tags=context.accounting_tags(op))
        return json.loads(c.text)

    @staticmethod
    def _view(c: CandidateView) -> dict[str, Any]:
        return {"id": c.id, "source": c.source, "func_name": c.func_name, "score": c.score,
                "metrics": dict(c.metrics) if c.metrics else None, "failure": c.failure}

    def _proposal(self, r: Mapping[str, Any], operation: str, parents: tuple[str, ...]
                  ) -> Proposal:
        return Proposal(source=r["source"], func_name=FUNC_NAME, operation=operation,
                        parents=parents, notes=r["notes"], proposer=self.name,
                        attempts=int(r.get("attempts", 1)), failures=list(r.get("failures", [])),
                        valid=bool(r.get("valid", True)),
                        meta={"edits": r["edits"], "genome": r["genome"],
                              "parent_parsed": r.get("parent_parsed", True),
                              "digest": digest(r["source"])})

    # -- Proposer operations -----------------------------------------------------------------------
    def initial_population(self, seed_source: str, n: int, *, context: OpContext
                           ) -> list[Proposal]:
        """``n`` distinct variants of the seed: variant 0 perturbs the seed's constants (AST
        rewrite), the others add one to three library components, jitter weights and sometimes
        switch the terminal mode. The seed is embedded as the base term unless it is itself an
        offline genome."""
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        try:
            genome_of(seed_source)
        except TransformError as e:
            raise ValueError(f"seed reward unusable for the offline proposer: {e}") from None
        rs = self._call("initial", {"seed_source": seed_source, "n": int(n)}, context)
        return [self._proposal(r, "initial", ()) for r in rs]

    def mutate(self, parent: CandidateView, reflection: str, *, context: OpContext) -> Proposal:
        """One minimal edit of ``parent`` (reweight, add, remove, swap form, terminal mode, base
        constants), guided half of the time by the reflection's prefer/avoid/increase/decrease
        lines."""
        r = self._call("mutation", {"parent": self._view(parent), "reflection": reflection},
                       context)
        return self._proposal(r, "mutation", (parent.id,))

    def crossover(self, a: CandidateView, b: CandidateView, reflection: str, *,
                  context: OpContext) -> Proposal:
        """Safety and terminal terms of the safer parent (lower CR, else higher score) with the
        progress and efficiency terms of the other."""
        r = self._call("crossover", {"a": self._view(a), "b": self._view(b),
                                     "reflection": reflection}, context)
        return self._proposal(r, "crossover", (a.id, b.id))

    def random_restart(self, *, context: OpContext) -> Proposal:
        """A random genome from the library (not derived from the population)."""
        return self._proposal(self._call("restart", {}, context), "restart", ())

    def refine(self, cand: CandidateView, feedback: Feedback, *, context: OpContext
               ) -> Proposal:
        """Feedback-driven edit: see :func:`~evonav.llm.offline.feedback.refine_metrics` and
        :func:`~evonav.llm.offline.feedback.refine_score`."""
        fb = {"score": feedback.score, "best_score": feedback.best_score,
              "metrics": dict(feedback.metrics) if feedback.metrics else None,
              "focus": feedback.focus}
        if feedback.error:
            fb["error"] = feedback.error
        r = self._call("refine", {"cand": self._view(cand), "feedback": fb}, context)
        return self._proposal(r, "refine", (cand.id,))

    def reflect(self, population: Sequence[CandidateView], *, context: OpContext,
                memory: str = "") -> str:
        """Which components and hyperparameters separate the better half of the population
        from the worse half, merged with the long-term tally carried in ``memory`` (the
        previous note; see :func:`~evonav.llm.offline.feedback.reflect`)."""
        if not population:
            return memory
        inputs: dict[str, Any] = {"population": [self._view(c) for c in population]}
        if memory:
            inputs["memory"] = memory
        r = self._call("reflect", inputs, context)
        return str(r["note"])

    def rank(self, cands: Sequence[CandidateView], metrics: Sequence[Mapping[str, float]], *,
             context: OpContext) -> Ranking:
        """The deterministic multi-objective order (:func:`~evonav.llm.base.fallback_order`);
        it is this proposer's own method, so ``fallback`` is False."""
        ids = [c.id for c in cands]
        if len(ids) != len(metrics):
            raise ValueError(f"rank: {len(ids)} candidates but {len(metrics)} metric dicts")
        r = self._call("rank", {"ids": ids, "metrics": [dict(m) for m in metrics]}, context)
        return Ranking(order=tuple(r["order"]), fallback=False,
                       reason="offline proposer: Pareto rank on (SR, CR, TR), then the "
                              "documented tie-break chain")
