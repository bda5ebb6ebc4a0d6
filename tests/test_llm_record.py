"""Record/replay store: content addressing, modes, exactness, crash safety."""

import json
import os

import pytest

from evonav.llm.chat import CallStats, ChatRequest, Completion
from evonav.llm.errors import ReplayMissError
from evonav.llm.record import ExchangeStore, RecordedBackend, exchange_key
from evonav.llm.usage import UsageLedger


class CountingBackend:
    """Answers with a counter, so every real call gives a new, distinguishable text."""

    name = "openai"
    model = "m"

    def __init__(self):
        self.calls = 0

    def complete(self, request, n=1):
        out = []
        for i in range(n):
            self.calls += 1
            out.append(Completion(text=f"answer {self.calls} \u00e9 {{x}}\n```", sample_index=i,
                                  prompt_tokens=10 if i == 0 else 0, completion_tokens=5,
                                  latency_s=0.01))
        return out, CallStats(http_calls=1, prompt_tokens=10, completion_tokens=5 * n,
                              latency_s=0.01)


def req(text="hello", **kw):
    return ChatRequest.of([("system", "s"), ("user", text)], "m", temperature=0.7, seed=1, **kw)


def test_request_digest_is_canonical():
    a, b = req(), req()
    assert a.digest("openai") == b.digest("openai")
    assert a.digest("openai") != req(text="hello!").digest("openai")
    assert a.digest("openai") != req(max_tokens=10).digest("openai")
    assert a.digest("openai") != a.digest("offline")
    with pytest.raises(ValueError, match="role"):
        ChatRequest.of([("robot", "x")], "m")


def test_record_then_replay_is_byte_identical(tmp_path):
    inner = CountingBackend()
    led = UsageLedger()
    rec = RecordedBackend(ExchangeStore(tmp_path, "record"), inner, led)
    first = [rec.complete(req("q1"), 3)[0], rec.complete(req("q2"), 1)[0],
             rec.complete(req("q1"), 3)[0]]          # same request again: new samples
    assert inner.calls == 7
    assert first[0][0].text != first[2][0].text
    rep = RecordedBackend(ExchangeStore(tmp_path, "replay"), None, UsageLedger(),
                          name="openai", model="m")
    again = [rep.complete(req("q1"), 3)[0], rep.complete(req("q2"), 1)[0],
             rep.complete(req("q1"), 3)[0]]
    for xs, ys in zip(first, again):
        assert [x.text.encode() for x in xs] == [y.text.encode() for y in ys]
        assert all(y.replayed for y in ys)
    assert rep.ledger.totals()["replayed_calls"] == 3
    assert rep.ledger.totals()["prompt_tokens"] == led.totals()["prompt_tokens"]


def test_replay_miss_names_the_request(tmp_path):
    RecordedBackend(ExchangeStore(tmp_path, "record"), CountingBackend()).complete(req("q1"), 1)
    rep = RecordedBackend(ExchangeStore(tmp_path, "replay"), None, name="openai", model="m")
    with pytest.raises(ReplayMissError) as ei:
        rep.complete(req("a different question"), 1, tags={"stage": "stage2"})
    msg = str(ei.value)
    assert "a different question" in msg and "model='m'" in msg and "stage2" in msg
    assert "holds 1 exchanges" in msg


def test_replay_without_store_folder_fails_clearly(tmp_path):
    with pytest.raises(ReplayMissError, match="does not exist"):
        ExchangeStore(tmp_path / "nothing", "replay")
    with pytest.raises(ValueError, match="llm.mode"):
        ExchangeStore(tmp_path, "sometimes")


def test_auto_mode_uses_entries_and_fills_gaps(tmp_path):
    inner = CountingBackend()
    RecordedBackend(ExchangeStore(tmp_path, "record"), inner).complete(req(), 2)
    inner2 = CountingBackend()
    auto = RecordedBackend(ExchangeStore(tmp_path, "auto"), inner2)
    comps, _ = auto.complete(req(), 3)          # samples 0, 1 recorded, 2 missing
    assert inner2.calls == 1
    assert [c.replayed for c in comps] == [True, True, False]
    assert len(ExchangeStore(tmp_path, "auto")) == 3


def test_entries_are_atomic_and_stray_temp_files_ignored(tmp_path):
    store = ExchangeStore(tmp_path, "record")
    RecordedBackend(store, CountingBackend()).complete(req(), 1)
    # a killed writer leaves only a temp file: not an entry
    (store.exchanges / "deadbeef.json.123.456.tmp").write_text('{"key": "dead')
    assert len(store) == 1
    (entry,) = store.entries()
    key = exchange_key(req().digest("openai"), 0, 0)
    assert entry["key"] == key and entry["request"]["messages"][1] == ["user", "hello"]
    assert entry["usage"] == {"prompt_tokens": 10, "completion_tokens": 5}
    # a corrupted entry is reported, not silently re-asked
    store.path_of(key).write_text("{broken")
    rep = RecordedBackend(ExchangeStore(tmp_path, "replay"), None, name="openai", model="m")
    with pytest.raises(ValueError, match="corrupt"):
        rep.complete(req(), 1)
    lines = (tmp_path / "transcript.jsonl").read_text().splitlines()
    assert json.loads(lines[0])["keys"] == [key]
    assert not any(p.endswith(".tmp") and str(os.getpid()) in p
                   for p in os.listdir(store.exchanges))


def test_without_store_only_accounts(tmp_path):
    led = UsageLedger()
    rb = RecordedBackend(None, CountingBackend(), led)
    rb.complete(req(), 2, tags={"stage": "s"})
    assert led.totals()["samples"] == 2 and list(tmp_path.iterdir()) == []
