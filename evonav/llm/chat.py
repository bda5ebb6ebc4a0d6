"""Chat-completion request/response types shared by the backend, the record store and the
proposers (no network code here)."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from typing import Any, Protocol, Sequence

#: Version of the canonical request encoding (part of every record key).
CANONICAL_VERSION = 1


@dataclass(frozen=True)
class ChatRequest:
    """One chat-completion request (everything that determines the answer distribution).

    Attributes:
        messages: ``((role, content), ...)``, roles ``system`` / ``user`` / ``assistant``.
        model: model name as the server knows it.
        temperature, top_p, max_tokens, seed: sampling parameters (None: server default).
        stop: stop sequences, or empty.
    """

    messages: tuple[tuple[str, str], ...]
    model: str
    temperature: float | None = None
    top_p: float | None = None
    max_tokens: int | None = None
    seed: int | None = None
    stop: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not self.messages:
            raise ValueError("ChatRequest needs at least one message")
        for m in self.messages:
            if (not isinstance(m, tuple) or len(m) != 2 or m[0] not in
                    ("system", "user", "assistant") or not isinstance(m[1], str)):
                raise ValueError(f"bad chat message {m!r}: expected (role, text) with role "
                                 "system/user/assistant")

    @classmethod
    def of(cls, messages: Sequence[tuple[str, str]], model: str, **sampling: Any) -> "ChatRequest":
        """Build from any sequence of ``(role, content)`` pairs."""
        return cls(messages=tuple((str(r), str(c)) for r, c in messages), model=model,
                   stop=tuple(sampling.pop("stop", ()) or ()), **sampling)

    def sampling(self) -> dict[str, Any]:
        """Sampling parameters that are set (for the API call and the canonical form)."""
        out: dict[str, Any] = {}
        for k in ("temperature", "top_p", "max_tokens", "seed"):
            v = getattr(self, k)
            if v is not None:
                out[k] = v
        if self.stop:
            out["stop"] = list(self.stop)
        return out

    def canonical(self, backend: str) -> dict[str, Any]:
        """JSON-able canonical form: backend kind, model, messages, sampling (no URL, no key)."""
        return {"v": CANONICAL_VERSION, "backend": backend, "model": self.model,
                "messages": [[r, c] for r, c in self.messages], "sampling": self.sampling()}

    def digest(self, backend: str) -> str:
        """SHA-256 hex of the canonical form (sorted keys, no whitespace)."""
        blob = json.dumps(self.canonical(backend), sort_keys=True, separators=(",", ":"),
                          ensure_ascii=False)
        return hashlib.sha256(blob.encode("utf-8")).hexdigest()

    def brief(self, width: int = 120) -> str:
        """Short description for error messages: model and the start of the last message."""
        last = self.messages[-1][1].strip().replace("\n", " ")
        return f"model={self.model!r}, last {self.messages[-1][0]} message: {last[:width]!r}"


@dataclass
class Completion:
    """One sampled answer.

    Attributes:
        text: the assistant message content ('' when the server returned none).
        finish_reason: ``stop``, ``length``, ... or None.
        sample_index: index of this sample within its request (0..n-1).
        prompt_tokens, completion_tokens: token usage attributed to this sample. With ``n > 1``
            in one call the server reports usage per call; the prompt tokens go to sample 0
            and the completion tokens are split evenly.
        latency_s: wall time of the HTTP call(s) that produced it, seconds.
        retries: retried attempts spent on it.
        replayed: True when it came from a record store instead of a server.
    """

    text: str
    finish_reason: str | None = None
    sample_index: int = 0
    prompt_tokens: int = 0
    completion_tokens: int = 0
    latency_s: float = 0.0
    retries: int = 0
    replayed: bool = False


@dataclass
class CallStats:
    """Statistics of one :meth:`Backend.complete` call (all HTTP attempts together)."""

    http_calls: int = 0
    retries: int = 0
    failures: int = 0
    prompt_tokens: int = 0
    completion_tokens: int = 0
    latency_s: float = 0.0
    errors: list[str] = field(default_factory=list)


class Backend(Protocol):
    """Anything that turns a :class:`ChatRequest` into ``n`` completions."""

    name: str   # backend kind, part of the record key ("openai", "offline", ...)
    model: str

    def complete(self, request: ChatRequest, n: int = 1) -> tuple[list[Completion], CallStats]:
        """``n`` samples for ``request`` (sample_index 0..n-1) and the call statistics."""
        ...
