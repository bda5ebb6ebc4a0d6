"""Errors raised by the LLM layer. Every message says what failed and what to do about it."""

from __future__ import annotations


class LLMError(RuntimeError):
    """Base class of every LLM-layer error."""


class LLMUnavailableError(LLMError):
    """The server could not be reached (connection refused, DNS, repeated timeouts)."""


class LLMRequestError(LLMError):
    """The server rejected the request for a reason retrying will not fix (4xx other than 429)."""


class LLMResponseError(LLMError):
    """The server kept answering with a body that is not a usable chat completion."""


class ReplayMissError(LLMError, LookupError):
    """Replay mode found no recorded exchange for a request."""


def unavailable_message(base_url: str, model: str, cause: str) -> str:
    """The message of :class:`LLMUnavailableError`: cause plus how to start a server."""
    return (
        f"cannot reach the LLM server at {base_url} (model {model!r}): {cause}\n"
        "Start an OpenAI-compatible server and point llm.base_url at it, for example:\n"
        f"  vLLM:      vllm serve {model} --port 8000        -> llm.base_url: http://127.0.0.1:8000/v1\n"
        "  Ollama:    ollama serve; ollama pull <model>      -> llm.base_url: http://127.0.0.1:11434/v1\n"
        "  llama.cpp: llama-server -m <model.gguf> --port 8080 -> llm.base_url: http://127.0.0.1:8080/v1\n"
        "or run without a model: set llm.proposer: offline (the built-in genetic-programming "
        "proposer), or llm.mode: replay with llm.replay_dir pointing at a recorded run."
    )
