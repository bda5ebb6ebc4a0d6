"""Usage ledger: aggregation by tags, prices, persistence."""

import json
import math

import pytest

from evonav.llm.usage import UsageLedger, price_cost


def _fill(led):
    led.add(backend="openai", model="m", tags={"stage": "stage1", "operation": "initial",
                                               "candidate": "c0"},
            samples=8, prompt_tokens=1000, completion_tokens=4000, retries=1, failures=1,
            latency_s=2.0)
    led.add(backend="openai", model="m", tags={"stage": "stage2", "operation": "refine",
                                               "candidate": "c0"},
            samples=1, prompt_tokens=500, completion_tokens=500, latency_s=1.0)
    led.add(backend="openai", model="m", tags={"stage": "stage2", "operation": "refine",
                                               "candidate": "c1"},
            samples=1, prompt_tokens=500, completion_tokens=250, latency_s=0.5, replayed=True)


def test_summary_by_stage_and_candidate_with_cost(tmp_path):
    led = UsageLedger(prices={"m": {"prompt_per_1k": 0.1, "completion_per_1k": 0.4}},
                      path=tmp_path / "u.jsonl")
    _fill(led)
    df = led.usage_summary("stage")
    assert df.loc["stage1", "prompt_tokens"] == 1000
    assert df.loc["stage2", "calls"] == 2
    assert df.loc["stage2", "replayed_calls"] == 1
    assert df.loc["stage1", "cost_usd"] == pytest.approx(0.1 + 1.6)
    assert df.loc["stage2", "latency_s_mean"] == pytest.approx(0.75)
    by_c = led.usage_summary(("stage", "candidate"), as_frame=False)
    assert by_c[("stage2", "c1")]["completion_tokens"] == 250
    tot = led.totals()
    assert tot["total_tokens"] == 6750 and tot["retries"] == 1 and tot["failures"] == 1
    # persisted, reloadable, torn last line skipped
    with open(tmp_path / "u.jsonl", "a") as f:
        f.write('{"backend": "openai", "mod')
    again = UsageLedger.load(tmp_path / "u.jsonl")
    assert again.totals() == tot


def test_no_price_gives_nan_and_star_price_applies():
    led = UsageLedger()
    _fill(led)
    assert math.isnan(led.usage_summary(()).loc[0, "cost_usd"])
    assert price_cost({"*": {"prompt_per_1k": 1.0}}, "other", 2000, 0) == pytest.approx(2.0)
    with pytest.raises(ValueError, match="prices"):
        price_cost({"m": {"prompt_per_1k": "cheap"}}, "m", 1, 1)


def test_load_rejects_corrupt_middle_line(tmp_path):
    p = tmp_path / "u.jsonl"
    led = UsageLedger(path=p)
    _fill(led)
    lines = p.read_text().splitlines()
    lines.insert(1, "garbage")
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match="line 2"):
        UsageLedger.load(p)
    assert json.loads(lines[0])["samples"] == 8
