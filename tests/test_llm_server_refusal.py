"""The paper preset (``llm.proposer: openai``) without a server: every stage that calls the
proposer refuses at its door, at once, with one message naming the URL it tried and the switch to
``llm.proposer: offline``, and no traceback; a server that answers anything passes the probe."""

from __future__ import annotations

import http.server
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml

from evonav.cli import main
from evonav.params import load_preset
from evonav.stages._reach import LLMServerUnreachableError, require_llm_server

#: Every stage that builds the proposer or the reward-design chat.
PROPOSER_STAGES = ("stage1", "stage2", "stage3", "eureka", "card", "card_trainall")


@pytest.fixture
def dead_url() -> str:
    """A loopback URL nothing listens on (a port the OS just handed out, then closed)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return f"http://127.0.0.1:{port}/v1"


def _paper_params(tmp_path: Path, base_url: str) -> Path:
    p = load_preset("paper")
    p["llm"]["base_url"] = base_url
    f = tmp_path / "paper.yaml"
    f.write_text(yaml.safe_dump(p))
    return f


def test_the_paper_preset_asks_the_papers_model_on_a_local_server():
    llm = load_preset("paper")["llm"]
    assert llm["proposer"] == "openai" and llm["model"] == "openai/gpt-oss-120b"
    assert llm["base_url"].startswith("http://127.0.0.1:") and llm["base_url"].endswith("/v1")


@pytest.mark.parametrize("stage", PROPOSER_STAGES)
def test_every_proposer_stage_refuses_without_a_server(stage, dead_url, tmp_path, capsys):
    """At the door: before any input is read (the stages' inputs do not exist here) and before
    the output folder is prepared; run.json records the refusal."""
    params = _paper_params(tmp_path, dead_url)
    out = tmp_path / "out" / stage
    t0 = time.monotonic()
    rc = main(["stage", stage, "--params", str(params), "--outdir", str(out), "--setting", "random"])
    err = capsys.readouterr().err
    assert rc == 1 and time.monotonic() - t0 < 30
    assert f"{dead_url}/models" in err and "llm.proposer: offline" in err
    assert "Traceback" not in err and err.count("\n") <= 3
    assert not (out / "fingerprint.txt").exists()  # nothing prepared, nothing cleared
    assert "LLMServerUnreachableError" in (out / "run.json").read_text()


def test_the_refusal_as_a_user_sees_it(dead_url, tmp_path):
    """``evonav preset paper`` then ``evonav stage stage1`` in a fresh process: exit status 1,
    one message on stderr, no traceback."""
    target = tmp_path / "params.yaml"
    env = {**os.environ, "EVONAV_ROOT": str(Path(__file__).resolve().parents[1])}
    subprocess.run([sys.executable, "-m", "evonav", "preset", "paper", "--target", str(target)],
                   check=True, capture_output=True, env=env)
    target.write_text(target.read_text().replace("http://127.0.0.1:8000/v1", dead_url))
    r = subprocess.run([sys.executable, "-m", "evonav", "stage", "stage1", "--params", str(target),
                        "--outdir", str(tmp_path / "s1")], capture_output=True, text=True, env=env,
                       timeout=120)
    assert r.returncode == 1, r.stderr
    assert dead_url in r.stderr and "llm.proposer: offline" in r.stderr
    assert "Traceback" not in r.stderr + r.stdout


class _Answer404(http.server.BaseHTTPRequestHandler):
    def do_GET(self):  # noqa: N802 - the http.server name
        self.send_response(404)
        self.end_headers()

    def log_message(self, *a):  # quiet
        pass


def test_any_http_answer_passes_the_probe():
    srv = http.server.HTTPServer(("127.0.0.1", 0), _Answer404)
    th = threading.Thread(target=srv.serve_forever, daemon=True)
    th.start()
    try:
        url = f"http://127.0.0.1:{srv.server_address[1]}/v1"
        require_llm_server({"llm": {"proposer": "openai", "base_url": url, "model": "m"}}, "stage1")
    finally:
        srv.shutdown()
        srv.server_close()


def test_a_server_that_never_answers_is_refused_after_the_short_timeout():
    """A listener that accepts and stays silent: refused after ``timeout_s``, not the client's
    minutes of retries."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        url = f"http://127.0.0.1:{s.getsockname()[1]}/v1"
        t0 = time.monotonic()
        with pytest.raises(LLMServerUnreachableError, match="no answer within 0.5 s"):
            require_llm_server({"llm": {"proposer": "openai", "base_url": url, "model": "m"}},
                               "eureka", timeout_s=0.5)
        assert time.monotonic() - t0 < 5


@pytest.mark.parametrize("llm", [{"proposer": "offline"},
                                 {"proposer": "openai", "mode": "replay", "base_url": None}])
def test_no_probe_without_a_live_server_to_ask(llm, dead_url):
    """The offline proposer and replay mode need no server: the door stays open."""
    require_llm_server({"llm": {**llm, **({"base_url": dead_url} if llm.get("base_url", 1) else {})}},
                       "stage1")


def test_no_base_url_is_refused_with_the_key_to_set():
    with pytest.raises(LLMServerUnreachableError, match="llm.base_url is not set"):
        require_llm_server({"llm": {"proposer": "openai", "model": "m", "base_url": None}}, "stage2")


def test_a_server_lost_mid_run_stops_the_cli_without_a_traceback(monkeypatch, tmp_path, capsys):
    """The client's own error (the server went away after the door) is one message too."""
    from evonav.llm.errors import LLMUnavailableError, unavailable_message
    from evonav.stages import stage2

    def boom(*a, **k):
        raise LLMUnavailableError(unavailable_message("http://127.0.0.1:9/v1", "m", "refused"))

    monkeypatch.setattr(stage2, "run", boom)
    rc = main(["stage", "stage2", "--params", str(_paper_params(tmp_path, "http://x/v1")),
               "--outdir", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 1 and "LLM server failed" in err and "llm.proposer: offline" in err
    assert "Traceback" not in err
