"""Issue 17: a model that never writes a valid reward. A scripted chat server answers only prose
or broken code; Stage I must fall back to the seed (reason recorded) or fail with a clear message
(per ``stage1.on_few_valid``), never rank or hand on an invalid candidate, and Stage II must
refuse a population holding one."""

from __future__ import annotations

import itertools
import json

import pytest

from evonav.data.collect import collect_dataset
from evonav.llm.backend import BackendConfig, OpenAIBackend
from evonav.llm.checking import make_checker
from evonav.llm.fake_server import FakeChatServer
from evonav.llm.llm_proposer import LLMProposer
from evonav.llm.record import ExchangeStore
from evonav.params import load_preset
from evonav.rewards.builtin import SEED_REWARD_SOURCE
from evonav.search.population import Individual, InvalidHandoffError
from evonav.search.stage1 import Stage1Config, Stage1Search, is_valid

USELESS = itertools.cycle([
    "I would reward the robot for reaching the goal and penalise collisions.",
    "```python\ndef compute_reward(inst, traj)\n    return 1.0\n```",          # syntax error
    "```python\ndef helper(x):\n    return x\n```",                           # no function
    "Sure! Here is a plan: first compute the distance to the goal, then ...",
])


def useless_responder(req):
    return next(USELESS)


class SeedOnlyEvaluator:
    """Scores every candidate that reaches it (only valid code should)."""

    def __init__(self):
        self.seen = []

    def __call__(self, inds):
        for i in inds:
            self.seen.append(i.id)
            i.score = 0.5


def _proposer(srv, outdir):
    backend = OpenAIBackend(BackendConfig(base_url=srv.base_url, model="useless", max_retries=0))
    return LLMProposer(backend, ExchangeStore(outdir / "llm", "record"),
                       {"max_attempts": 2, "seed": 0}, checker=make_checker(smoke=False))


def test_useless_model_falls_back_to_the_seed_and_never_ranks_invalid(tmp_path):
    cfg = Stage1Config(population=4, generations=2, max_repairs=1, seed=0)
    ev = SeedOnlyEvaluator()
    with FakeChatServer(responder=useless_responder) as srv:
        s = Stage1Search(cfg, _proposer(srv, tmp_path), ev, SEED_REWARD_SOURCE, tmp_path)
        final = s.run()
    assert [i.id for i in final] == ["s1-g00-seed"]
    assert ev.seen == ["s1-g00-seed"], "invalid proposals must never reach the evaluator"
    assert s.empty_generations == [1, 2]
    by_id = {i.id: i for i in s.history}
    for ids in s.populations[1:]:
        assert all(is_valid(by_id[i]) for i in ids), "an invalid individual became elite/survivor"
    assert not any(i.id.endswith("e") for i in s.history), "no clones"
    msg = s.handoff_problem(needed=2)
    assert "1 valid candidate" in msg and "needs 2" in msg
    assert "syntax" in msg and "no_function" in msg
    assert str(tmp_path / "llm") in msg and "max_tokens" in msg and "max_attempts" in msg
    m = s.write_outputs(final, handoff=False)
    assert not (tmp_path / "population.json").exists()
    assert m["generations_without_valid"] == [1, 2] and m["valid_final"] == 1
    assert m["answers_tried"] > m["candidates"] - 1
    assert {r["kind"] for r in m["failure_kinds"]} >= {"syntax", "no_function"}
    s.write_outputs(final, handoff=True)
    pop = json.loads((tmp_path / "population.json").read_text())
    assert [c["id"] for c in pop["candidates"]] == ["s1-g00-seed"]
    assert all(c["failure"] is None and c["score"] is not None for c in pop["candidates"])


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    folder = tmp_path_factory.mktemp("ds")
    collect_dataset("random", 2, 4).save(folder)
    return folder


def _stage_params(srv, dataset, on_few):
    p = load_preset("smoke")
    p["stage1"].update({"dataset": str(dataset), "population": 4, "generations": 2,
                        "max_repairs": 1, "on_few_valid": on_few, "workers": 1})
    p["llm"].update({"proposer": "openai", "base_url": srv.base_url, "model": "useless",
                     "max_attempts": 2, "max_retries": 0, "smoke": False})
    return p


def test_stage1_stage_fails_or_continues_per_param(tmp_path, tiny_dataset):
    from evonav.stages import stage1, stage2

    with FakeChatServer(responder=useless_responder) as srv:
        with pytest.raises(stage1.Stage1HandoffError, match="valid candidate") as exc:
            stage1.run(_stage_params(srv, tiny_dataset, "fail"), tmp_path / "fail")
        assert "What to change" in str(exc.value)
        m = json.loads((tmp_path / "fail" / "metrics.json").read_text())
        assert m["handoff_short"] and m["generations_without_valid"] == [1, 2]
        assert not (tmp_path / "fail" / "population.json").exists()
        params = _stage_params(srv, tiny_dataset, "continue")
        m2 = stage1.run(params, tmp_path / "cont")
        pop = json.loads((tmp_path / "cont" / "population.json").read_text())
        assert [c["id"] for c in pop["candidates"]] == ["s1-g00-seed"]
        assert m2["best_score1"] == m2["seed_score1"]
        log = (tmp_path / "cont" / "log.txt").read_text()
        assert "NO VALID CANDIDATE" in log
        # Stage II accepts the (valid) seed-only hand-off; the old bug's population it refuses
        # (inside the server's block: a dead server is refused at the stage's door first)
        bad = dict(pop)
        bad["candidates"] = pop["candidates"] + [Individual(
            id="s1-g01-c01e", generation=1, source="def compute_reward(inst, traj):\n  return x\n",
            func_name="compute_reward", operation="mutation").to_dict()]
        bad["candidates"][0] = {**bad["candidates"][0], "failure": {"kind": "invalid_proposal",
                                                                     "message": "syntax: bad"}}
        (tmp_path / "bad.json").write_text(json.dumps(bad))
        params["stage2"].update({"input": str(tmp_path / "bad.json"), "population": 2})
        with pytest.raises(InvalidHandoffError, match="never ran") as exc:
            stage2.run(params, tmp_path / "s2")
        assert "s1-g00-seed failed (invalid_proposal" in str(exc.value)
        assert "s1-g01-c01e was never measured" in str(exc.value)
        assert not (tmp_path / "s2" / "checkpoints").exists(), "no training may start"
