"""Is an OpenAI-compatible server there? A short ``GET <base_url>/models`` before a long run (the
``llm_comparison`` stage), so a dead server is reported at once, with the reason, instead of after
the client's retries. (Kept out of ``evonav/llm`` so the search stages' DVC dependencies do not
change.)"""

from __future__ import annotations

import socket
import urllib.error
import urllib.request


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
