"""Is an OpenAI-compatible server there? A short ``GET <base_url>/models`` before a long run, so a
dead server is reported at once, with the reason, instead of after the client's retries.

Two users: the ``llm_comparison`` stage (a configuration whose server does not answer is a
``not run`` row) and the door of every stage that calls the proposer (``stage1``, ``stage2``,
``stage3``, ``eureka``, ``card``, ``card_trainall``): :func:`require_llm_server` refuses there,
before anything is read, trained or cleared, with one message naming the URL tried and the switch
to the offline proposer. (Kept out of ``evonav/llm`` so the LLM layer stays free of stage errors.)
"""

from __future__ import annotations

import socket
import urllib.error
import urllib.request
from typing import Any, Mapping

from evonav.stages._errors import StageError

#: Seconds the stage-door probe waits for an answer (any HTTP status counts as one).
PROBE_TIMEOUT_S = 5.0


class LLMServerUnreachableError(StageError):
    """``llm.proposer: openai`` (not replaying) and no server answers at ``llm.base_url``."""


def server_reachable(base_url: str | None, timeout_s: float = 3.0) -> tuple[bool, str]:
    """``(True, "")`` when anything answers HTTP at ``base_url`` (any status: a 401 or 404 still
    means a server is listening; the run itself then says what is wrong), else ``(False,
    reason)``: no base_url, connection refused, DNS failure, timeout."""
    if not base_url:
        return False, "no server configured (base_url is null)"
    url = str(base_url).rstrip("/") + "/models"
    try:
        with urllib.request.urlopen(urllib.request.Request(url, method="GET"), timeout=timeout_s):
            return True, ""
    except urllib.error.HTTPError:
        return True, ""
    except urllib.error.URLError as e:
        return False, f"server not reachable at {base_url}: {e.reason}"
    except (socket.timeout, TimeoutError):
        return False, f"server not reachable at {base_url}: no answer within {timeout_s:g} s"
    except (OSError, ValueError) as e:
        return False, f"server not reachable at {base_url}: {e}"


def needs_server(llm: Mapping[str, Any]) -> bool:
    """Whether the ``llm`` group asks a live server: ``proposer: openai`` and not ``mode:
    replay`` (a replay reads its recorded store; ``auto`` asks for what is not recorded)."""
    return str(llm.get("proposer", "offline")) == "openai" and str(llm.get("mode", "auto")) != "replay"


def refusal(stage: str, llm: Mapping[str, Any], why: str) -> str:
    """The one message of :class:`LLMServerUnreachableError`."""
    url, model = llm.get("base_url"), llm.get("model")
    prefix = f"server not reachable at {url}: "
    why = why[len(prefix):] if why.startswith(prefix) else why
    where = (f"GET {str(url).rstrip('/')}/models got no answer ({why})" if url
             else "llm.base_url is not set")
    return (f"{stage} needs the LLM server of llm.proposer: openai (model {model!r}), and {where}. "
            f"Start the server (e.g. vllm serve {model or '<model>'} --port 8000, then "
            "llm.base_url: http://127.0.0.1:8000/v1; docs/llm.md), or run without a model: set "
            "llm.proposer: offline (the built-in offline proposer; its rows compare search "
            "procedures, not LLMs), or llm.mode: replay with llm.replay_dir pointing at a "
            "recorded run.")


def require_llm_server(params: Mapping[str, Any], stage: str,
                       timeout_s: float = PROBE_TIMEOUT_S) -> None:
    """Refuse (:class:`LLMServerUnreachableError`) when ``params['llm']`` needs a server and
    none answers ``GET <base_url>/models`` within ``timeout_s`` seconds; else return."""
    llm = dict(params.get("llm") or {})
    if not needs_server(llm):
        return
    ok, why = server_reachable(llm.get("base_url"), timeout_s)
    if not ok:
        raise LLMServerUnreachableError(refusal(stage, llm, why))
