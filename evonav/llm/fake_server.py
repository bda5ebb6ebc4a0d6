"""A scripted chat-completions server on 127.0.0.1 (stdlib only), for tests and offline demos.

It speaks enough of the OpenAI protocol (``POST /v1/chat/completions``, ``GET /v1/models``) for the
production client to run unchanged against it, and it can misbehave on purpose: delays, error
statuses with headers, truncated bodies, malformed JSON, answers without choices.

Usage::

    with FakeChatServer(responder=lambda req: "```python\\n...\\n```") as srv:
        srv.script.append(Action(status=429, headers={"Retry-After": "0.1"}))
        backend = OpenAIBackend(BackendConfig(base_url=srv.base_url, model="fake"))

``responder(request_json) -> str`` answers every request the script does not cover; the request
JSON is the decoded body (``messages``, ``n``, ``seed``, ...). ``srv.requests`` lists every decoded
body received, in order; ``srv.max_inflight`` is the largest number of requests handled at once.
"""

from __future__ import annotations

import json
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any, Callable


@dataclass
class Action:
    """What the server does for one request.

    Attributes:
        texts: answer contents (one choice each); None: ask the responder (``n`` times).
        delay_s: sleep before answering (to trigger client timeouts).
        status: HTTP status (200 = a normal completion).
        headers: extra response headers.
        body: raw body bytes to send instead of a completion (malformed bodies).
        truncate_to: send only this many bytes of the body while announcing its full length.
        usage: ``(prompt_tokens, completion_tokens)`` to report.
    """

    texts: list[str] | None = None
    delay_s: float = 0.0
    status: int = 200
    headers: dict[str, str] = field(default_factory=dict)
    body: bytes | None = None
    truncate_to: int | None = None
    usage: tuple[int, int] | None = None


def _default_responder(req: dict[str, Any]) -> str:
    return "```python\nimport numpy as np\n\ndef compute_reward(inst, traj):\n    return 0.0\n```"


class FakeChatServer:
    """Threaded local HTTP server; use as a context manager (see module docstring)."""

    def __init__(self, responder: Callable[[dict[str, Any]], str] | None = None,
                 model: str = "fake-model") -> None:
        self.responder = responder or _default_responder
        self.model = model
        self.script: deque[Action] = deque()
        self.requests: list[dict[str, Any]] = []
        self.inflight = 0
        self.max_inflight = 0
        self._lock = threading.Lock()
        self._httpd: ThreadingHTTPServer | None = None
        self._thread: threading.Thread | None = None

    @property
    def base_url(self) -> str:
        assert self._httpd is not None, "server not started"
        host, port = self._httpd.server_address[:2]
        return f"http://{host}:{port}/v1"

    def start(self) -> "FakeChatServer":
        server = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, *args: Any) -> None:  # quiet
                pass

            def _send(self, status: int, body: bytes, headers: dict[str, str] | None = None,
                      truncate_to: int | None = None) -> None:
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(body)))
                for k, v in (headers or {}).items():
                    self.send_header(k, v)
                if truncate_to is not None:
                    self.send_header("Connection", "close")
                self.end_headers()
                try:
                    self.wfile.write(body if truncate_to is None else body[:truncate_to])
                    self.wfile.flush()
                except (BrokenPipeError, ConnectionResetError):
                    pass
                if truncate_to is not None:
                    self.close_connection = True

            def do_GET(self) -> None:
                if self.path.rstrip("/").endswith("/models"):
                    body = json.dumps({"object": "list", "data": [
                        {"id": server.model, "object": "model", "owned_by": "fake"}]}).encode()
                    self._send(200, body)
                else:
                    self._send(404, b'{"error": {"message": "not found"}}')

            def do_POST(self) -> None:
                length = int(self.headers.get("Content-Length", "0"))
                raw = self.rfile.read(length)
                try:
                    req = json.loads(raw)
                except json.JSONDecodeError:
                    self._send(400, b'{"error": {"message": "bad json"}}')
                    return
                if not self.path.rstrip("/").endswith("/chat/completions"):
                    self._send(404, b'{"error": {"message": "unknown path"}}')
                    return
                with server._lock:
                    server.requests.append(req)
                    action = server.script.popleft() if server.script else Action()
                    server.inflight += 1
                    server.max_inflight = max(server.max_inflight, server.inflight)
                try:
                    self._answer(req, action)
                finally:
                    with server._lock:
                        server.inflight -= 1

            def _answer(self, req: dict[str, Any], action: Action) -> None:
                if action.delay_s:
                    time.sleep(action.delay_s)
                if action.status != 200:
                    body = action.body or json.dumps({"error": {
                        "message": f"scripted status {action.status}",
                        "type": "scripted"}}).encode()
                    self._send(action.status, body, action.headers, action.truncate_to)
                    return
                if action.body is not None:
                    self._send(200, action.body, action.headers, action.truncate_to)
                    return
                n = int(req.get("n") or 1)
                texts = action.texts if action.texts is not None else [
                    server.responder(req) for _ in range(n)]
                pt, ct = action.usage or (sum(len(str(m.get("content", "")).split())
                                              for m in req.get("messages", [])),
                                          sum(len(t.split()) for t in texts))
                body = json.dumps({
                    "id": f"chatcmpl-{len(server.requests)}", "object": "chat.completion",
                    "created": int(time.time()), "model": req.get("model", server.model),
                    "choices": [{"index": i, "message": {"role": "assistant", "content": t},
                                 "finish_reason": "stop"} for i, t in enumerate(texts)],
                    "usage": {"prompt_tokens": pt, "completion_tokens": ct,
                              "total_tokens": pt + ct},
                }).encode()
                self._send(200, body, action.headers, action.truncate_to)

        self._httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self._httpd.daemon_threads = True
        self._thread = threading.Thread(target=self._httpd.serve_forever, daemon=True,
                                        kwargs={"poll_interval": 0.05})
        self._thread.start()
        return self

    def stop(self) -> None:
        if self._httpd is not None:
            self._httpd.shutdown()
            self._httpd.server_close()
            self._httpd = None
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None

    def __enter__(self) -> "FakeChatServer":
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.stop()
