"""OpenAI-compatible chat-completions backend (vLLM, Ollama, llama.cpp server, hosted APIs).

Uses the official ``openai`` SDK (v1+ API) with the SDK's own retries switched off, so that the
retry policy is ours and observable: bounded attempts with exponential backoff and jitter on
connection errors, timeouts, 429 (``Retry-After`` honoured) and 5xx, and on bodies that are not a
usable chat completion (truncated, malformed, no choices). Other 4xx answers fail at once.
A semaphore bounds the number of HTTP requests in flight across threads (``concurrency``).
"""

from __future__ import annotations

import email.utils
import os
import random
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Callable

from evonav.llm.chat import CallStats, ChatRequest, Completion
from evonav.llm.errors import (LLMRequestError, LLMResponseError, LLMUnavailableError,
                               unavailable_message)

SAMPLE_MODES = ("n", "fanout")


@dataclass(frozen=True)
class BackendConfig:
    """Settings of :class:`OpenAIBackend` (params group ``llm``).

    Attributes:
        base_url: server URL including ``/v1`` (e.g. ``http://127.0.0.1:8000/v1``).
        model: model name as served.
        api_key_env: name of the environment variable holding the API key; when unset or empty
            the key ``"EMPTY"`` is sent (local servers ignore it).
        timeout_s: per-request timeout, seconds.
        max_retries: retries after the first attempt (total attempts = max_retries + 1).
        backoff_base_s, backoff_max_s: exponential backoff ``min(max, base * 2**k)`` scaled by
            a jitter factor drawn uniformly from [0.5, 1.0].
        retry_after_max_s: cap on a server's ``Retry-After``.
        concurrency: maximum HTTP requests in flight (all threads together).
        sample_mode: ``"n"`` asks for n choices in one request (missing ones are fanned out);
            ``"fanout"`` sends n requests, sample i with ``seed + i``.
    """

    base_url: str
    model: str
    api_key_env: str = "OPENAI_API_KEY"
    timeout_s: float = 120.0
    max_retries: int = 4
    backoff_base_s: float = 1.0
    backoff_max_s: float = 30.0
    retry_after_max_s: float = 120.0
    concurrency: int = 4
    sample_mode: str = "n"

    def __post_init__(self) -> None:
        if not self.base_url or not self.model:
            raise ValueError("llm.base_url and llm.model must be set for the openai proposer")
        if self.timeout_s <= 0 or self.max_retries < 0 or self.concurrency < 1:
            raise ValueError(f"bad backend settings: timeout_s={self.timeout_s}, "
                             f"max_retries={self.max_retries}, concurrency={self.concurrency}")
        if self.sample_mode not in SAMPLE_MODES:
            raise ValueError(f"llm.sample_mode must be one of {SAMPLE_MODES}, "
                             f"got {self.sample_mode!r}")


def parse_retry_after(value: str | None, now: float | None = None) -> float | None:
    """Seconds to wait from a ``Retry-After`` header (delta seconds or HTTP date), or None."""
    if value is None:
        return None
    value = value.strip()
    try:
        return max(0.0, float(value))
    except ValueError:
        pass
    try:
        dt = email.utils.parsedate_to_datetime(value)
    except (TypeError, ValueError):
        return None
    if dt is None:
        return None
    return max(0.0, dt.timestamp() - (time.time() if now is None else now))


class _Retryable(Exception):
    def __init__(self, kind: str, message: str, delay: float | None = None) -> None:
        super().__init__(message)
        self.kind = kind  # "connection" | "rate_limit" | "server" | "malformed" | "truncated"
        self.delay = delay


class OpenAIBackend:
    """Chat completions from an OpenAI-compatible server.

    Args:
        config: :class:`BackendConfig`.
        rng: random source for the backoff jitter (seeded for reproducible waits in tests).
        sleep: the sleep function (``time.sleep``).
    """

    name = "openai"

    def __init__(self, config: BackendConfig, *, rng: random.Random | None = None,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        from openai import OpenAI

        self.config = config
        self.model = config.model
        key = os.environ.get(config.api_key_env, "") if config.api_key_env else ""
        self._client = OpenAI(base_url=config.base_url, api_key=key or "EMPTY",
                              timeout=config.timeout_s, max_retries=0)
        self._sem = threading.BoundedSemaphore(config.concurrency)
        self._rng = rng or random.Random()
        self._rng_lock = threading.Lock()
        self._sleep = sleep

    # -- public ----------------------------------------------------------------------------------
    def complete(self, request: ChatRequest, n: int = 1) -> tuple[list[Completion], CallStats]:
        """``n`` samples for ``request``; see :class:`BackendConfig` for ``sample_mode``.

        Raises:
            LLMUnavailableError: the server could not be reached within the retries.
            LLMRequestError: a non-retryable 4xx answer (bad model name, bad key, ...).
            LLMResponseError: the server kept failing (5xx, 429, unusable bodies).
        """
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        stats = CallStats()
        out: list[Completion] = []
        if self.config.sample_mode == "n":
            out.extend(self._call(request, n, request.seed, stats))
        missing = n - len(out)
        if missing > 0:
            base = len(out)
            seeds = [None if request.seed is None else request.seed + base + i
                     for i in range(missing)]
            if missing == 1:
                results = [self._call(request, 1, seeds[0], stats)]
            else:
                with ThreadPoolExecutor(max_workers=min(missing, self.config.concurrency)) as ex:
                    results = list(ex.map(lambda s: self._call(request, 1, s, stats), seeds))
            for r in results:
                out.extend(r[:1])
        for i, c in enumerate(out[:n]):
            c.sample_index = i
        return out[:n], stats

    # -- one request with retries ----------------------------------------------------------------
    def _call(self, request: ChatRequest, n: int, seed: int | None, stats: CallStats
              ) -> list[Completion]:
        cfg = self.config
        kwargs: dict[str, Any] = {"model": request.model,
                                  "messages": [{"role": r, "content": c}
                                               for r, c in request.messages]}
        samp = request.sampling()
        samp.pop("seed", None)
        kwargs.update(samp)
        if seed is not None:
            kwargs["seed"] = seed
        if n > 1:
            kwargs["n"] = n
        errors: list[_Retryable] = []
        retries = 0
        for attempt in range(cfg.max_retries + 1):
            t0 = time.perf_counter()
            try:
                with self._sem:
                    t0 = time.perf_counter()
                    try:
                        resp = self._client.chat.completions.create(**kwargs)
                    finally:
                        dt = time.perf_counter() - t0
                comps = self._parse(resp, dt)
            except _Retryable as e:
                errors.append(e)
            except Exception as e:  # noqa: BLE001 - classified below
                errors.append(self._classify(e, request))
            else:
                with _STATS_LOCK:
                    stats.http_calls += 1
                    stats.latency_s += dt
                    stats.prompt_tokens += sum(c.prompt_tokens for c in comps)
                    stats.completion_tokens += sum(c.completion_tokens for c in comps)
                for c in comps:
                    c.retries = retries
                return comps
            err = errors[-1]
            with _STATS_LOCK:
                stats.http_calls += 1
                stats.failures += 1
                stats.latency_s += time.perf_counter() - t0
                stats.errors.append(f"{err.kind}: {err}")
            if attempt == cfg.max_retries:
                break
            retries += 1
            with _STATS_LOCK:
                stats.retries += 1
            self._sleep(self._delay(attempt, err))
        try:
            self._give_up(errors, request)
        except (LLMUnavailableError, LLMResponseError) as e:
            e.stats = stats  # type: ignore[attr-defined]
            raise
        raise AssertionError("unreachable")  # pragma: no cover

    def _delay(self, attempt: int, err: _Retryable) -> float:
        cfg = self.config
        if err.delay is not None:
            return min(err.delay, cfg.retry_after_max_s)
        with self._rng_lock:
            jitter = 0.5 + 0.5 * self._rng.random()
        return min(cfg.backoff_max_s, cfg.backoff_base_s * (2.0 ** attempt)) * jitter

    def _parse(self, resp: Any, latency: float) -> list[Completion]:
        choices = getattr(resp, "choices", None)
        if not isinstance(choices, list) or not choices:
            raise _Retryable("malformed", f"response has no choices: {str(resp)[:200]!r}")
        usage = getattr(resp, "usage", None)
        pt = int(getattr(usage, "prompt_tokens", 0) or 0) if usage is not None else 0
        ct = int(getattr(usage, "completion_tokens", 0) or 0) if usage is not None else 0
        k = len(choices)
        out = []
        for j, ch in enumerate(sorted(choices, key=lambda c: getattr(c, "index", 0) or 0)):
            msg = getattr(ch, "message", None)
            text = getattr(msg, "content", None) if msg is not None else None
            if text is not None and not isinstance(text, str):
                raise _Retryable("malformed", f"choice {j} content is not text: {text!r:.200}")
            out.append(Completion(
                text=text or "", finish_reason=getattr(ch, "finish_reason", None), sample_index=j,
                prompt_tokens=pt if j == 0 else 0,
                completion_tokens=ct // k + (1 if j < ct % k else 0),
                latency_s=latency if j == 0 else 0.0))
        return out

    def _classify(self, e: Exception, request: ChatRequest) -> _Retryable:
        import openai

        if isinstance(e, openai.APITimeoutError):
            return _Retryable("connection", f"timed out after {self.config.timeout_s} s")
        if isinstance(e, openai.APIConnectionError):
            cause = e.__cause__ or e
            if type(cause).__name__ in ("RemoteProtocolError", "DecodingError"):
                # the server answered but the body broke off / was undecodable
                return _Retryable("truncated", f"incomplete response body "
                                               f"({type(cause).__name__}: {cause})")
            return _Retryable("connection", f"{type(cause).__name__}: {cause}")
        if isinstance(e, openai.APIStatusError):
            status = e.status_code
            body = ""
            try:
                body = e.response.text[:300]
            except Exception:  # noqa: BLE001
                pass
            if status == 429:
                ra = parse_retry_after(e.response.headers.get("retry-after"))
                return _Retryable("rate_limit", f"429 rate limited ({body})", ra)
            if status >= 500:
                return _Retryable("server", f"HTTP {status} ({body})")
            hint = ""
            if status == 401 or status == 403:
                hint = f" - set the API key in the environment variable {self.config.api_key_env!r}"
            elif status == 404:
                hint = (f" - is the model {request.model!r} served at {self.config.base_url}? "
                        "(check GET /v1/models)")
            raise LLMRequestError(f"HTTP {status} from {self.config.base_url}: {body}{hint}") from e
        if isinstance(e, (openai.APIResponseValidationError, ValueError, TypeError,
                          AttributeError, KeyError)):
            return _Retryable("malformed", f"unusable response body ({type(e).__name__}: "
                                           f"{str(e)[:200]})")
        raise e

    def _give_up(self, errors: list[_Retryable], request: ChatRequest) -> None:
        cfg = self.config
        summary = "; ".join(f"{e.kind}: {e}" for e in errors[-3:])
        attempts = len(errors)
        if all(e.kind == "connection" for e in errors):
            raise LLMUnavailableError(unavailable_message(
                cfg.base_url, request.model, f"{attempts} attempt(s) failed, last: {errors[-1]}"))
        raise LLMResponseError(f"{cfg.base_url} failed {attempts} attempt(s) for "
                               f"{request.brief(60)}; last errors: {summary}")


_STATS_LOCK = threading.Lock()
