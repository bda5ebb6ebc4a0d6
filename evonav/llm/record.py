"""Content-addressed record/replay of every proposer exchange.

Layout of a store folder (usually ``<run outdir>/llm``, tracked by DVC with the run)::

    exchanges/<key>.json   one file per (request, occurrence, sample index); written atomically
    transcript.jsonl       append-only call log (keys in call order + tags), for reading only

``key = sha256(canonical request | occurrence | sample index)``. The canonical request holds the
backend kind, model, messages and sampling parameters (not the URL or the API key), see
:meth:`evonav.llm.chat.ChatRequest.canonical`. ``occurrence`` counts how often the same request
was issued before in this process (0, 1, ...): asking twice for the same prompt at temperature
> 0 records two different answers, and a replay hands them back in the same order. A replay
is therefore exact as long as the search issues its requests in the same order, which it does
because every decision it makes depends only on earlier answers.

Modes:
    ``record``: always ask the backend, (over)write the entries.
    ``replay``: never ask; a missing entry raises :class:`ReplayMissError` naming the request.
    ``auto``: use an entry when present, otherwise ask and record.

A file is written to a temporary name, fsynced and renamed, so a killed process leaves either the
whole entry or nothing (a stray ``*.tmp`` is ignored).
"""

from __future__ import annotations

import hashlib
import json
import os
import threading
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Mapping

from evonav.llm.chat import Backend, CallStats, ChatRequest, Completion
from evonav.llm.errors import ReplayMissError
from evonav.llm.usage import UsageLedger

MODES = ("record", "replay", "auto")
ENTRY_FORMAT = 1


def exchange_key(request_digest: str, occurrence: int, sample_index: int) -> str:
    """Record key of one sample: sha256 hex of ``digest|occurrence|sample_index``."""
    blob = f"{request_digest}|{int(occurrence)}|{int(sample_index)}".encode()
    return hashlib.sha256(blob).hexdigest()


class ExchangeStore:
    """The folder of recorded exchanges (see module docstring).

    Args:
        folder: store folder (created unless ``mode == "replay"``).
        mode: ``record`` | ``replay`` | ``auto``.
    """

    def __init__(self, folder: str | os.PathLike, mode: str = "auto") -> None:
        if mode not in MODES:
            raise ValueError(f"llm.mode must be one of {MODES}, got {mode!r}")
        self.folder = Path(folder)
        self.mode = mode
        self.exchanges = self.folder / "exchanges"
        if mode == "replay":
            if not self.exchanges.is_dir():
                raise ReplayMissError(
                    f"replay mode: {self.exchanges} does not exist; point llm.replay_dir at the "
                    "'llm' folder of a recorded run, or use llm.mode: auto / record")
        else:
            self.exchanges.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._occurrences: dict[str, int] = {}

    # -- keys ------------------------------------------------------------------------------------
    def next_occurrence(self, request_digest: str) -> int:
        """0 for the first time ``request_digest`` is seen by this store object, then 1, 2, ..."""
        with self._lock:
            k = self._occurrences.get(request_digest, 0)
            self._occurrences[request_digest] = k + 1
            return k

    # -- entries ---------------------------------------------------------------------------------
    def path_of(self, key: str) -> Path:
        return self.exchanges / f"{key}.json"

    def get(self, key: str) -> dict[str, Any] | None:
        """The entry stored under ``key``, or None."""
        p = self.path_of(key)
        try:
            text = p.read_text(encoding="utf-8")
        except FileNotFoundError:
            return None
        try:
            return json.loads(text)
        except json.JSONDecodeError as e:
            raise ValueError(f"record store entry {p} is corrupt ({e}); delete it to re-record")

    def put(self, entry: Mapping[str, Any]) -> None:
        """Write ``entry`` (must have ``key``) atomically."""
        if self.mode == "replay":
            raise RuntimeError("ExchangeStore.put called in replay mode")
        p = self.path_of(entry["key"])
        tmp = p.with_name(f"{p.name}.{os.getpid()}.{threading.get_ident()}.tmp")
        data = json.dumps(entry, sort_keys=True, indent=1, ensure_ascii=False, default=str)
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)

    def log(self, line: Mapping[str, Any]) -> None:
        """Append one line to ``transcript.jsonl`` (not in replay mode)."""
        if self.mode == "replay":
            return
        with self._lock, open(self.folder / "transcript.jsonl", "a", encoding="utf-8") as f:
            f.write(json.dumps(line, sort_keys=True, ensure_ascii=False, default=str) + "\n")
            f.flush()

    def __len__(self) -> int:
        return sum(1 for _ in self.exchanges.glob("*.json"))

    def entries(self) -> list[dict[str, Any]]:
        """All stored entries (unordered)."""
        return [json.loads(p.read_text(encoding="utf-8"))
                for p in sorted(self.exchanges.glob("*.json"))]


class RecordedBackend:
    """A :class:`~evonav.llm.chat.Backend` that records to / replays from an
    :class:`ExchangeStore` and books every call in a :class:`~evonav.llm.usage.UsageLedger`.

    Args:
        store: the exchange store (its mode decides what happens); None: no recording, the
            calls are only booked in the ledger.
        inner: the real backend; may be None in replay mode (then ``name``/``model`` must be
            given).
        ledger: usage ledger (a fresh one without prices if None).
        name, model: backend kind and model for the record keys when ``inner`` is None.
    """

    def __init__(self, store: ExchangeStore | None, inner: Backend | None = None,
                 ledger: UsageLedger | None = None, *, name: str | None = None,
                 model: str | None = None) -> None:
        mode = store.mode if store is not None else "off"
        if inner is None and mode != "replay":
            raise ValueError(f"mode {mode!r} needs a real backend to ask")
        if inner is None and (name is None or model is None):
            raise ValueError("RecordedBackend without an inner backend needs name= and model=")
        self.store = store
        self.mode = mode
        self.inner = inner
        self.ledger = ledger if ledger is not None else UsageLedger()
        self.name: str = name or inner.name  # type: ignore[union-attr]
        self.model: str = model or inner.model  # type: ignore[union-attr]

    def complete(self, request: ChatRequest, n: int = 1, *,
                 tags: Mapping[str, Any] | None = None) -> tuple[list[Completion], CallStats]:
        """``n`` completions for ``request``, from the store or the inner backend.

        Raises:
            ReplayMissError: replay mode and some sample is not recorded.
            LLMError subclasses from the inner backend.
        """
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        tags = dict(tags or {})
        digest = request.digest(self.name)
        store = self.store
        occ = store.next_occurrence(digest) if store is not None else 0
        keys = [exchange_key(digest, occ, i) for i in range(n)]
        found: dict[int, dict[str, Any]] = {}
        if store is not None and store.mode in ("replay", "auto"):
            for i, k in enumerate(keys):
                e = store.get(k)
                if e is not None:
                    found[i] = e
        missing = [i for i in range(n) if i not in found]
        if missing and store is not None and store.mode == "replay":
            raise ReplayMissError(
                f"replay: no recorded answer for sample(s) {missing} of request {digest[:12]} "
                f"(occurrence {occ}, {request.brief()}, tags {tags}); the store "
                f"{store.folder} holds {len(store)} exchanges. The run diverged from "
                "the recorded one (different params, prompts or code), or the record is incomplete;"
                " use llm.mode: auto to fill the gaps from a server.")
        out: dict[int, Completion] = {}
        stats = CallStats()
        for i, e in found.items():
            out[i] = Completion(text=e["response"]["text"],
                                finish_reason=e["response"].get("finish_reason"),
                                sample_index=i, prompt_tokens=e["usage"]["prompt_tokens"],
                                completion_tokens=e["usage"]["completion_tokens"],
                                latency_s=e.get("latency_s", 0.0), retries=e.get("retries", 0),
                                replayed=True)
        if found:
            self.ledger.add(backend=self.name, model=self.model, tags=tags, samples=len(found),
                            prompt_tokens=sum(c.prompt_tokens for c in out.values()),
                            completion_tokens=sum(c.completion_tokens for c in out.values()),
                            retries=0, failures=0,
                            latency_s=sum(c.latency_s for c in out.values()), replayed=True)
        if missing:
            assert self.inner is not None
            t0 = time.time()
            try:
                fresh, stats = self.inner.complete(request, len(missing))
            except Exception as e:
                st = getattr(e, "stats", None)
                self.ledger.add(backend=self.name, model=self.model, tags=tags, samples=0,
                                prompt_tokens=0, completion_tokens=0, ok=False,
                                retries=st.retries if st else 0,
                                failures=st.failures if st else 1,
                                latency_s=st.latency_s if st else time.time() - t0)
                raise
            self.ledger.add(backend=self.name, model=self.model, tags=tags, samples=len(fresh),
                            prompt_tokens=stats.prompt_tokens,
                            completion_tokens=stats.completion_tokens, retries=stats.retries,
                            failures=stats.failures, latency_s=stats.latency_s)
            created = datetime.now(timezone.utc).isoformat()
            for i, c in zip(missing, fresh):
                c.sample_index = i
                out[i] = c
                if store is None:
                    continue
                store.put({
                    "format": ENTRY_FORMAT, "key": keys[i], "request_digest": digest,
                    "occurrence": occ, "sample_index": i, "request": request.canonical(self.name),
                    "response": {"text": c.text, "finish_reason": c.finish_reason},
                    "usage": {"prompt_tokens": c.prompt_tokens,
                              "completion_tokens": c.completion_tokens},
                    "latency_s": c.latency_s, "retries": c.retries, "tags": tags,
                    "created": created,
                })
        if store is not None:
            store.log({"t": time.time(), "request_digest": digest, "occurrence": occ,
                       "keys": keys, "replayed": sorted(found), "tags": tags})
        return [out[i] for i in range(n)], stats
