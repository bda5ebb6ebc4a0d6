"""Token, call and cost accounting for LLM (and offline) proposer calls.

Every call to a backend through :class:`evonav.llm.record.RecordedBackend` adds one
:class:`CallRecord` to a :class:`UsageLedger`, tagged with the operation's stage, generation,
operation name and any extra tags (e.g. candidate id). :meth:`UsageLedger.usage_summary`
aggregates them by any tag. Costs come from a price table ``{model: {"prompt_per_1k": $,
"completion_per_1k": $}}`` (params ``llm.prices``); a ``"*"`` entry applies to unlisted models.
Replayed calls keep the token counts of the original exchange and are flagged ``replayed`` so that
the cost table can show what the run cost when it was recorded versus what the replay cost (0).
"""

from __future__ import annotations

import json
import os
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

SUMMARY_COLUMNS = ("calls", "replayed_calls", "samples", "prompt_tokens", "completion_tokens",
                   "total_tokens", "retries", "failures", "latency_s_total", "latency_s_mean",
                   "cost_usd")


@dataclass(frozen=True)
class CallRecord:
    """One backend call.

    Attributes:
        backend, model: who answered.
        tags: accounting tags (stage, generation, operation, candidate, ...).
        samples: completions returned.
        prompt_tokens, completion_tokens: tokens reported by the server (recorded values on replay).
        retries: retried HTTP attempts; failures: failed HTTP attempts (including retried ones).
        latency_s: wall time of the HTTP attempts, seconds (recorded value on replay).
        ok: the call produced completions.
        replayed: answered from the record store.
        cost_usd: from the price table, None when the model has no price.
        t: UNIX time the record was made.
    """

    backend: str
    model: str
    tags: dict[str, Any]
    samples: int
    prompt_tokens: int
    completion_tokens: int
    retries: int
    failures: int
    latency_s: float
    ok: bool
    replayed: bool
    cost_usd: float | None
    t: float = field(default_factory=time.time)


def price_cost(prices: Mapping[str, Mapping[str, float]] | None, model: str,
               prompt_tokens: int, completion_tokens: int) -> float | None:
    """Dollar cost of a call from a price table (per 1,000 tokens); None if no price applies."""
    if not prices:
        return None
    p = prices.get(model, prices.get("*"))
    if p is None:
        return None
    try:
        return (prompt_tokens / 1000.0 * float(p.get("prompt_per_1k", 0.0))
                + completion_tokens / 1000.0 * float(p.get("completion_per_1k", 0.0)))
    except (TypeError, ValueError) as e:
        raise ValueError(f"llm.prices[{model!r}] must map prompt_per_1k / completion_per_1k to "
                         f"numbers, got {dict(p)!r}") from e


class UsageLedger:
    """Thread-safe list of :class:`CallRecord`, optionally appended to a JSONL file.

    Args:
        prices: price table (see module docstring), or None for no costs.
        path: if given, every record is appended to this JSONL file as it is added (a killed
            process loses at most the line being written; :meth:`load` skips a torn last line).
    """

    def __init__(self, prices: Mapping[str, Mapping[str, float]] | None = None,
                 path: str | os.PathLike | None = None) -> None:
        self.prices = dict(prices or {})
        self.path = Path(path) if path is not None else None
        self._records: list[CallRecord] = []
        self._lock = threading.Lock()
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)

    def add(self, *, backend: str, model: str, tags: Mapping[str, Any], samples: int,
            prompt_tokens: int, completion_tokens: int, retries: int = 0, failures: int = 0,
            latency_s: float = 0.0, ok: bool = True, replayed: bool = False) -> CallRecord:
        """Record one call and return the record (cost filled in from the price table)."""
        rec = CallRecord(backend=backend, model=model, tags=dict(tags), samples=int(samples),
                         prompt_tokens=int(prompt_tokens), completion_tokens=int(completion_tokens),
                         retries=int(retries), failures=int(failures), latency_s=float(latency_s),
                         ok=bool(ok), replayed=bool(replayed),
                         cost_usd=price_cost(self.prices, model, prompt_tokens, completion_tokens))
        with self._lock:
            self._records.append(rec)
            if self.path is not None:
                line = json.dumps(asdict(rec), sort_keys=True, default=str)
                with open(self.path, "a", encoding="utf-8") as f:
                    f.write(line + "\n")
                    f.flush()
        return rec

    @property
    def records(self) -> list[CallRecord]:
        """A copy of the records so far, in call order."""
        with self._lock:
            return list(self._records)

    @classmethod
    def load(cls, path: str | os.PathLike,
             prices: Mapping[str, Mapping[str, float]] | None = None) -> "UsageLedger":
        """Read a ledger JSONL file (a torn final line from a killed process is skipped).

        Costs are recomputed from ``prices`` when given, else the stored costs are kept.
        """
        led = cls(prices=prices)
        lines = Path(path).read_text(encoding="utf-8").splitlines()
        for i, line in enumerate(lines):
            if not line.strip():
                continue
            try:
                d = json.loads(line)
            except json.JSONDecodeError:
                if i == len(lines) - 1:
                    break  # torn last line
                raise ValueError(f"{path}: line {i + 1} is not valid JSON") from None
            if prices:
                d["cost_usd"] = price_cost(prices, d["model"], d["prompt_tokens"],
                                           d["completion_tokens"])
            led._records.append(CallRecord(**d))
        return led

    def usage_summary(self, by: str | Sequence[str] = ("stage",), *, as_frame: bool = True
                      ) -> Any:
        """Aggregate the records by tag(s).

        Args:
            by: tag name(s) to group by, e.g. ``"stage"``, ``("stage", "operation")``,
                ``"candidate"``; ``()`` gives one total row. Records without a tag group under
                ``None``.
            as_frame: return a pandas DataFrame (index = the group keys); else a dict
                ``{group_tuple: {column: value}}``.
        Returns:
            Columns :data:`SUMMARY_COLUMNS`. ``cost_usd`` is NaN (frame) / None (dict) when no
            record of the group has a price; replayed calls count their recorded tokens and cost.
        """
        by = (by,) if isinstance(by, str) else tuple(by)
        groups: dict[tuple, dict[str, Any]] = {}
        for r in self.records:
            key = tuple(r.tags.get(k) for k in by)
            g = groups.setdefault(key, {c: 0 for c in SUMMARY_COLUMNS} | {"cost_usd": None})
            g["calls"] += 1
            g["replayed_calls"] += int(r.replayed)
            g["samples"] += r.samples
            g["prompt_tokens"] += r.prompt_tokens
            g["completion_tokens"] += r.completion_tokens
            g["total_tokens"] += r.prompt_tokens + r.completion_tokens
            g["retries"] += r.retries
            g["failures"] += r.failures
            g["latency_s_total"] += r.latency_s
            if r.cost_usd is not None:
                g["cost_usd"] = (g["cost_usd"] or 0.0) + r.cost_usd
        for g in groups.values():
            g["latency_s_mean"] = g["latency_s_total"] / g["calls"] if g["calls"] else 0.0
        if not as_frame:
            return groups
        import pandas as pd

        rows = [{**dict(zip(by, k)), **v} for k, v in groups.items()]
        df = pd.DataFrame(rows, columns=[*by, *SUMMARY_COLUMNS])
        df["cost_usd"] = df["cost_usd"].astype(float)
        return df.set_index(list(by)) if by else df

    def totals(self) -> dict[str, Any]:
        """One dict with the overall sums (the ``by=()`` summary)."""
        g = self.usage_summary((), as_frame=False)
        return dict(g.get((), {c: 0 for c in SUMMARY_COLUMNS} | {"cost_usd": None}))
