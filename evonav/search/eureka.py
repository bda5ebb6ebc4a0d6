"""Eureka (Ma et al., 2023) on the crowd-navigation simulator, with EvoNav's LLM layer, sandbox,
training recipe and accounting.

The loop, per iteration ``i < I``:

1. messages: the system prompt and the task (interface + one-line description); from the second
   iteration on also the context response and its feedback (4 messages, never a growing
   history). The context is the previous iteration's best sample (released code; the paper's
   "best reward of the previous iteration"), or with ``context: global`` the best so far;
2. K samples are asked for in one request; each answer is extracted, put in component form
   and checked (loader + sandboxed smoke test); an answer that does not pass is not trained and
   its feedback is the error text;
3. every valid sample is trained in full (Stage III recipe and budget) in confined workers
   (:func:`evonav.search.reward_design.train_all`); a training that fails is a failure with
   its error text, and is never ranked;
4. the iteration's best is the sample with the highest training-time success (the maximum over
   training of the success rate); its feedback is the reward reflection: the component
   statistics sampled every tenth of training with max / mean / min, then rewriting hints.
   When no sample was measured the context becomes the first failed sample and its error.

The global best (highest training-time success over all iterations) is handed to the final
protocol as ``best/reward.py``. Resume: one file per finished iteration
(``iterations/iXX.json``) plus the training checkpoints; with the LLM transcript (``llm/``) a
restarted run reaches the same result.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

from evonav.llm import rd_prompts as P
from evonav.runrecord import write_json
from evonav.search import reward_design as rd


@dataclass(frozen=True)
class EurekaConfig:
    """iterations: I; samples: K per iteration (paper: I = 5, K = 16); context: "iteration"
    (previous iteration's best) or "global" (best so far); last_samples: what the last iteration
    asks for when fewer than K (an equal search budget's remainder,
    :func:`evonav.search.budget.eureka_schedule`; None = K)."""

    iterations: int = 5
    samples: int = 16
    context: str = "iteration"
    last_samples: int | None = None

    def __post_init__(self) -> None:
        if self.iterations < 1 or self.samples < 1:
            raise ValueError("eureka.iterations and eureka.samples must be >= 1")
        if self.context not in ("iteration", "global"):
            raise ValueError(f"eureka.context must be 'iteration' or 'global', got {self.context!r}")
        if self.last_samples is not None and not 1 <= self.last_samples <= self.samples:
            raise ValueError(f"eureka last_samples must be in [1, samples = {self.samples}], "
                             f"got {self.last_samples}")

    def samples_in(self, i: int) -> int:
        """Samples asked for in iteration ``i`` (0-based)."""
        last = i == self.iterations - 1 and self.last_samples is not None
        return int(self.last_samples) if last else self.samples

    def fingerprint(self) -> dict[str, Any]:
        """The loop settings (``last_samples`` absent when unset: as before the option)."""
        d = asdict(self)
        if self.last_samples is None:
            d.pop("last_samples")
        return d


def task_messages(system: str = "", task: str = "") -> list[tuple[str, str]]:
    from evonav.rewards.interface import interface_markdown

    return [("system", system or P.SYSTEM.substitute()),
            ("user", task or P.TASK.substitute(task=P.TASK_LINE, interface=interface_markdown()))]


class EurekaSearch:
    """One Eureka run in ``outdir`` (see the module docstring).

    ``chat``: a :class:`evonav.llm.conversation.ChatSession`; ``checker``: ``(code, name) ->
    CheckResult`` (default: loader + smoke test); ``train``: replaces
    :func:`~evonav.search.reward_design.train_all` in tests.
    """

    def __init__(self, cfg: EurekaConfig, tcfg: rd.TrainingConfig, chat: Any,
                 outdir: str | Path, *, checker: Callable | None = None,
                 train: Callable | None = None, log: Callable[[str], None] | None = None):
        from evonav.llm.checking import make_checker

        self.cfg, self.tcfg, self.chat = cfg, tcfg, chat
        self.outdir = Path(outdir)
        self.checker = checker or make_checker(smoke=True)
        self.train = train or rd.train_all
        self.log = log or (lambda m: None)
        self.iterations: list[dict[str, Any]] = []
        self.costs: list[dict[str, Any]] = []

    def fingerprint(self) -> dict[str, Any]:
        return {"eureka": self.cfg.fingerprint(), "training": self.tcfg.fingerprint(),
                "model": self.chat.model}

    # ------------------------------------------------------------------ one iteration
    def messages(self, context: dict[str, Any] | None) -> list[tuple[str, str]]:
        msgs = task_messages()
        if context is not None:
            msgs += [("assistant", context["response"]), ("user", context["feedback"])]
        return msgs

    def _feedback(self, runs: list[Any]) -> str:
        return P.EUREKA_FEEDBACK.substitute(steps=self.tcfg.train_steps,
                                            stats=rd.stats_text(runs),
                                            rates=rd.rates_line(rd.final_rates(runs)))

    def _iteration(self, i: int, context: dict[str, Any] | None) -> dict[str, Any]:
        msgs = self.messages(context)
        comps = self.chat.ask(msgs, self.cfg.samples_in(i), key=("eureka", self.tcfg.seed, self.tcfg.setting, i),
                              tags={"stage": self.tcfg.stage, "generation": i,
                                    "operation": "sample", "setting": self.tcfg.setting})
        samples = []
        for j, c in enumerate(comps):
            cid = f"eu-i{i:02d}-s{j:02d}"
            source, err = rd.prepare(c.text, self.checker)
            samples.append({"id": cid, "iteration": i, "sample": j, "response": c.text,
                            "source": source, "valid": err is None, "error": err,
                            "success": None, "rates": {}, "feedback": None,
                            **rd.designer_record(c.text)})
        ok = [s for s in samples if s["valid"]]
        rdir = self.outdir / "iterations" / f"i{i:02d}"
        results = self.train(self.tcfg, [(s["id"], s["source"]) for s in ok], rdir,
                             self.outdir / "checkpoints")
        for s in samples:
            if not s["valid"]:
                s["feedback"] = P.EXEC_ERROR.substitute(error=s["error"])
                continue
            runs = results[s["id"]]
            self.costs.extend(rd.cost_rows(self.tcfg.stage, i, s["id"], runs))
            s["costs"] = rd.cost_rows(self.tcfg.stage, i, s["id"], runs)
            fail = rd.failure_text(runs)
            if fail is not None:
                s["error"] = fail
                s["feedback"] = P.EXEC_ERROR.substitute(error=fail)
                continue
            s["success"] = rd.training_success(runs)
            s["rates"] = rd.final_rates(runs)
            s["env_steps"] = sum(r.env_steps for r in runs)
            s["feedback"] = self._feedback(runs)
        measured = [s for s in samples if s["success"] is not None]
        best = max(measured, key=lambda s: (s["success"], -s["sample"])) if measured else None
        return {"iteration": i, "messages": [list(m) for m in msgs], "samples": samples,
                "best": best["id"] if best else None,
                "execute_rate": len(measured) / len(samples) if samples else 0.0}

    # ------------------------------------------------------------------ the loop
    def _path(self, i: int) -> Path:
        return self.outdir / "iterations" / f"i{i:02d}.json"

    def run(self) -> dict[str, Any] | None:
        """Run (or resume) all iterations; returns the global best sample (None if no sample
        was ever measured)."""
        context = None
        for i in range(self.cfg.iterations):
            p = self._path(i)
            it = rd.load_json(p)
            if it is not None:
                if it.get("fingerprint") != self.fingerprint():
                    raise ValueError(f"{p} was made with other settings; use a fresh folder")
                self.costs.extend(c for s in it["samples"] for c in s.get("costs", []))
                self.log(f"eureka iteration {i}: loaded")
            else:
                it = self._iteration(i, context)
                it["fingerprint"] = self.fingerprint()
                write_json(p, it)
                self.log(f"eureka iteration {i}: best {it['best']} " + ", ".join(
                    f"{s['id']}={_fmt(s['success'])}" for s in it["samples"]))
            self.iterations.append(it)
            context = self._next_context(it, context)
        return self.best()

    def _next_context(self, it: dict[str, Any], context: dict[str, Any] | None
                      ) -> dict[str, Any] | None:
        by_id = {s["id"]: s for s in it["samples"]}
        if self.cfg.context == "global" and self.best() is not None:
            b = self.best()
        elif it["best"] is not None:
            b = by_id[it["best"]]
        elif context is not None and context.get("success") is not None:
            return context  # nothing measured this time: keep the measured context
        else:
            b = it["samples"][0] if it["samples"] else None
        if b is None:
            return context
        return {"id": b["id"], "response": b["response"], "feedback": b["feedback"],
                "success": b["success"]}

    def all_samples(self) -> list[dict[str, Any]]:
        return [s for it in self.iterations for s in it["samples"]]

    def best(self) -> dict[str, Any] | None:
        measured = [s for s in self.all_samples() if s["success"] is not None]
        if not measured:
            return None
        return max(measured, key=lambda s: (s["success"], -s["iteration"], -s["sample"]))

    def failures(self) -> tuple[int, list[tuple[str, str]]]:
        """``(answers tried, [(id, error text)] of every sample never measured)`` (what a run
        without a winner reports, :mod:`evonav.search.no_winner`)."""
        samples = self.all_samples()
        return len(samples), [(s["id"], s["error"] or "not measured") for s in samples
                              if s["success"] is None]

    def history_rows(self) -> list[dict[str, Any]]:
        return [{"iteration": s["iteration"], "sample": s["sample"], "id": s["id"],
                 "valid": s["valid"], "trained": s["valid"], "failed": s["success"] is None,
                 "error": s["error"], "success": s["success"],
                 **{k: s["rates"].get(k) for k in ("SR", "CR", "TR")},
                 "iteration_best": s["id"] == next(it["best"] for it in self.iterations
                                                   if it["iteration"] == s["iteration"])}
                for s in self.all_samples()]


def _fmt(v: Any) -> str:
    return "failed" if v is None else f"{v:.2f}"
