"""The OpenAI-compatible backend against a real HTTP server on 127.0.0.1 (stdlib, in a thread),
through the production openai-SDK code path."""

import os
import socket
import threading
import time

import pytest

from evonav.llm.backend import BackendConfig, OpenAIBackend, parse_retry_after
from evonav.llm.chat import ChatRequest
from evonav.llm.errors import LLMRequestError, LLMResponseError, LLMUnavailableError
from evonav.llm.fake_server import Action, FakeChatServer

OK_BODY = (b'{"id":"x","object":"chat.completion","created":0,"model":"m","choices":[{"index":0,'
           b'"message":{"role":"assistant","content":"fine"},"finish_reason":"stop"}],'
           b'"usage":{"prompt_tokens":3,"completion_tokens":1,"total_tokens":4}}')


@pytest.fixture()
def server():
    with FakeChatServer(responder=lambda req: f"echo {req['messages'][-1]['content']}") as srv:
        yield srv


def backend(srv, **kw):
    cfg = dict(base_url=srv.base_url, model="fake-model", timeout_s=2.0, max_retries=2,
               backoff_base_s=0.01, backoff_max_s=0.05)
    cfg.update(kw)
    return OpenAIBackend(BackendConfig(**cfg))


REQ = ChatRequest.of([("system", "be brief"), ("user", "hi")], "fake-model", temperature=0.5,
                     max_tokens=64, seed=7)


def test_scripted_answer_and_request_fields(server):
    server.script.append(Action(texts=["```python\ndef compute_reward(inst, traj):\n"
                                       "    return 1.0\n```"], usage=(12, 9)))
    (c,), st = backend(server).complete(REQ, 1)
    assert c.text.startswith("```python") and c.finish_reason == "stop"
    assert (c.prompt_tokens, c.completion_tokens) == (12, 9)
    assert (st.http_calls, st.retries, st.failures) == (1, 0, 0)
    body = server.requests[0]
    assert body["model"] == "fake-model" and body["temperature"] == 0.5
    assert body["max_tokens"] == 64 and body["seed"] == 7 and "n" not in body
    assert body["messages"] == [{"role": "system", "content": "be brief"},
                                {"role": "user", "content": "hi"}]


def test_n_samples_in_one_call(server):
    server.script.append(Action(texts=["a", "b", "c"], usage=(10, 7)))
    comps, st = backend(server).complete(REQ, 3)
    assert [c.text for c in comps] == ["a", "b", "c"]
    assert [c.sample_index for c in comps] == [0, 1, 2]
    assert sum(c.completion_tokens for c in comps) == 7 and comps[0].prompt_tokens == 10
    assert server.requests[0]["n"] == 3 and st.http_calls == 1


def test_server_ignoring_n_is_topped_up_by_fanout(server):
    server.script.append(Action(texts=["only one"]))
    comps, st = backend(server).complete(REQ, 3)
    assert len(comps) == 3 and comps[0].text == "only one"
    assert [r.get("seed") for r in server.requests[1:]] == [8, 9] or \
        sorted(r.get("seed") for r in server.requests[1:]) == [8, 9]
    assert st.http_calls == 3


def test_fanout_respects_concurrency(server):
    for _ in range(6):
        server.script.append(Action(delay_s=0.15))
    b = backend(server, sample_mode="fanout", concurrency=2)
    t0 = time.perf_counter()
    comps, st = b.complete(REQ, 6)
    elapsed = time.perf_counter() - t0
    assert len(comps) == 6 and st.http_calls == 6
    assert server.max_inflight == 2
    assert sorted(r["seed"] for r in server.requests) == [7, 8, 9, 10, 11, 12]
    assert elapsed >= 0.4   # 3 waves of 0.15 s


def test_timeout_is_retried(server):
    server.script.append(Action(delay_s=0.8))
    (c,), st = backend(server, timeout_s=0.3).complete(REQ, 1)
    assert c.text == "echo hi"
    assert st.retries == 1 and st.failures == 1 and "connection" in st.errors[0]


def test_429_retry_after_is_respected(server):
    server.script.append(Action(status=429, headers={"Retry-After": "0.3"}))
    t0 = time.perf_counter()
    (c,), st = backend(server).complete(REQ, 1)
    assert time.perf_counter() - t0 >= 0.3
    assert c.text == "echo hi" and st.retries == 1 and "rate_limit" in st.errors[0]


@pytest.mark.parametrize("action,kind", [
    (Action(status=500), "server"),
    (Action(status=503), "server"),
    (Action(body=OK_BODY, truncate_to=40), "truncated"),
    (Action(body=b"<html>gateway hiccup</html>"), "malformed"),
    (Action(body=b'{"id": "x", "choices": []}'), "malformed"),
])
def test_transient_failures_are_retried(server, action, kind):
    server.script.append(action)
    (c,), st = backend(server).complete(REQ, 1)
    assert c.text == "echo hi"
    assert st.retries == 1 and st.errors[0].startswith(kind)


def test_persistent_5xx_gives_up_with_summary(server):
    for _ in range(3):
        server.script.append(Action(status=500))
    with pytest.raises(LLMResponseError, match=r"failed 3 attempt\(s\).*HTTP 500"):
        backend(server).complete(REQ, 1)
    assert len(server.requests) == 3


def test_4xx_is_not_retried(server):
    server.script.append(Action(status=404))
    with pytest.raises(LLMRequestError, match="is the model 'fake-model' served"):
        backend(server).complete(REQ, 1)
    server.script.append(Action(status=401))
    with pytest.raises(LLMRequestError, match="OPENAI_API_KEY"):
        backend(server).complete(REQ, 1)
    assert len(server.requests) == 2


def test_answer_without_code_block_is_returned_as_text(server):
    server.script.append(Action(texts=["I think you should reward progress."]))
    (c,), _ = backend(server).complete(REQ, 1)
    assert c.text == "I think you should reward progress."


def test_unreachable_server_says_how_to_start_one():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()   # nothing listens there now
    b = OpenAIBackend(BackendConfig(base_url=f"http://127.0.0.1:{port}/v1", model="gpt-oss-120b",
                                    timeout_s=1.0, max_retries=1, backoff_base_s=0.01))
    with pytest.raises(LLMUnavailableError) as ei:
        b.complete(ChatRequest.of([("user", "hi")], "gpt-oss-120b"), 1)
    msg = str(ei.value)
    for needle in ("vllm serve gpt-oss-120b", "ollama serve", "/v1", "llm.proposer: offline",
                   "llm.mode: replay"):
        assert needle in msg


def test_api_key_comes_from_the_named_env_var(server, monkeypatch):
    monkeypatch.setenv("EVONAV_TEST_KEY", "sk-test-123")
    b = backend(server, api_key_env="EVONAV_TEST_KEY")
    assert b._client.api_key == "sk-test-123"
    monkeypatch.delenv("EVONAV_TEST_KEY")
    assert backend(server, api_key_env="EVONAV_TEST_KEY")._client.api_key == "EMPTY"


def test_bad_config_is_rejected():
    with pytest.raises(ValueError, match="base_url"):
        BackendConfig(base_url="", model="m")
    with pytest.raises(ValueError, match="sample_mode"):
        BackendConfig(base_url="http://x/v1", model="m", sample_mode="many")
    with pytest.raises(ValueError, match="concurrency"):
        BackendConfig(base_url="http://x/v1", model="m", concurrency=0)


def test_parse_retry_after():
    assert parse_retry_after("2") == 2.0
    assert parse_retry_after(None) is None and parse_retry_after("soon") is None
    assert parse_retry_after("Wed, 21 Oct 2015 07:28:00 GMT", now=1445412470.0) == 10.0


def test_threads_share_the_backend(server):
    b = backend(server, concurrency=3)
    for _ in range(8):
        server.script.append(Action(delay_s=0.05))
    results = []
    ts = [threading.Thread(target=lambda: results.append(b.complete(REQ, 1)[0][0].text))
          for _ in range(8)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    assert results == ["echo hi"] * 8 and server.max_inflight <= 3


@pytest.mark.llm
def test_real_server_roundtrip():
    """Opt-in: EVONAV_LLM_BASE_URL (and EVONAV_LLM_MODEL) point at a real server."""
    url = os.environ.get("EVONAV_LLM_BASE_URL")
    if not url:
        pytest.skip("EVONAV_LLM_BASE_URL not set")
    model = os.environ.get("EVONAV_LLM_MODEL", "gpt-oss-120b")
    b = OpenAIBackend(BackendConfig(base_url=url, model=model, timeout_s=300,
                                    api_key_env=os.environ.get("EVONAV_LLM_API_KEY_ENV",
                                                               "OPENAI_API_KEY")))
    (c,), st = b.complete(ChatRequest.of([("user", "Reply with the word: ready")], model,
                                         max_tokens=256, temperature=0.0), 1)
    assert c.text.strip() and st.http_calls >= 1
