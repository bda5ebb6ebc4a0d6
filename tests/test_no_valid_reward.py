"""Issue 26, item 7: a model that never writes a valid reward, in every search. A scripted chat
server answers only prose or broken code. The eureka and card stages and llm_comparison must end
as Stage I does: a refusal (NoValidRewardError, a StageError: the CLI prints it without a
traceback and exits 1) naming the answers tried, the failure kinds with an example each, the
transcript and what to change; with ``on_few_valid: continue`` they finish without a winner and
record it, and the final stages then say the search found no valid reward."""

from __future__ import annotations

import itertools
import json

import pandas as pd
import pytest
import yaml

from evonav.cli import main
from evonav.llm.fake_server import FakeChatServer
from evonav.params import load_preset
from evonav.stages import card, eureka, final_card, final_eureka
from evonav.stages._errors import NoValidRewardError, StageError


def useless_responder():
    answers = itertools.cycle([
        "I would reward the robot for reaching the goal and penalise collisions.",
        "```python\ndef compute_reward(inst, traj)\n    return 1.0\n```",     # syntax error
        "```python\ndef helper(x):\n    return x\n```",                      # no reward function
    ])
    return lambda req: next(answers)


@pytest.fixture()
def server():
    with FakeChatServer(responder=useless_responder()) as srv:
        yield srv


def _params(srv, tmp_path, on_few="fail"):
    p = load_preset("smoke")
    p["llm"] = dict(p["llm"], proposer="openai", base_url=srv.base_url, model="useless",
                    max_retries=0)
    for g in ("eureka", "card"):
        p[g] = dict(p[g], on_few_valid=on_few)
    methods = dict(p["final_eval"]["methods"])
    for m in ("eureka", "card"):
        methods[m] = dict(methods[m], reward=f"file:{tmp_path}/{m}/{{setting}}/best/reward.py")
    p["final_eval"] = dict(p["final_eval"], methods=methods, cache_dir=str(tmp_path / "cache"))
    return p


STAGES = {"eureka": (eureka, final_eureka, "Eureka"), "card": (card, final_card, "CARD")}


@pytest.mark.parametrize("name", sorted(STAGES))
def test_search_refuses_with_the_reasons(name, server, tmp_path):
    stage, _, label = STAGES[name]
    out = tmp_path / name / "random"
    with pytest.raises(NoValidRewardError) as exc:
        stage.run(_params(server, tmp_path), out, setting="random")
    msg = str(exc.value)
    assert isinstance(exc.value, StageError)
    assert f"The {label} search ended without a valid reward" in msg
    # smoke, equal search budget: Eureka asks 2 + 2 samples (evonav.search.budget: 26,176
    # env-steps of 6,144 per training); CARD: one answer per request, repairs included
    if name == "card":
        answers = len(server.requests)
    else:
        cfg = stage.config_from_params(_params(server, tmp_path))
        answers = sum(cfg.samples_in(i) for i in range(cfg.iterations))
        assert answers == 4
    assert f"none of its {answers} answer(s)" in msg
    assert "syntax x" in msg and "e.g." in msg
    assert f"Transcript: {out / 'llm'}" in msg
    assert f"{name}.on_few_valid: continue" in msg and "llm.proposer: offline" in msg
    m = json.loads((out / "metrics.json").read_text())
    assert m["best_id"] is None and m["on_few_valid"] == "fail" and m["trainings"] == 0
    rec = json.loads((out / "best" / "no_valid_reward.json").read_text())
    assert rec["answers_tried"] == answers and rec["message"] == msg
    assert {r["kind"] for r in rec["failure_kinds"]} >= {"syntax"}
    assert not (out / "best" / "reward.py").exists()


def test_cli_prints_the_refusal_without_a_traceback(server, tmp_path, capsys):
    pfile = tmp_path / "params.yaml"
    pfile.write_text(yaml.safe_dump(_params(server, tmp_path)))
    out = tmp_path / "eureka" / "random"
    rc = main(["stage", "eureka", "--params", str(pfile), "--outdir", str(out),
               "--setting", "random"])
    err = capsys.readouterr().err
    assert rc == 1
    assert "Traceback" not in err and "ended without a valid reward" in err
    assert "on_few_valid" in err and str(out / "llm") in err
    # the final stage that needs the winner: one clear message, not "run the search first"
    rc = main(["stage", "final_eureka", "--params", str(pfile), "--outdir",
               str(tmp_path / "final"), "--setting", "random"])
    err = capsys.readouterr().err
    assert rc == 1 and "Traceback" not in err
    assert "the Eureka search found no valid reward (see " in err
    assert str(out / "best" / "no_valid_reward.json") in err
    assert "run the search stage" not in err


@pytest.mark.parametrize("name", sorted(STAGES))
def test_continue_finishes_without_a_winner_and_final_says_so(name, server, tmp_path):
    stage, final, label = STAGES[name]
    p = _params(server, tmp_path, on_few="continue")
    out = tmp_path / name / "random"
    m = stage.run(p, out, setting="random")
    assert m["best_id"] is None and m["on_few_valid"] == "continue"
    assert m["no_valid_reward"] == str(out / "best" / "no_valid_reward.json")
    assert "finishing without a winner" in (out / "log.txt").read_text()
    with pytest.raises(NoValidRewardError, match=f"the {label} search found no valid reward"):
        final.run(p, tmp_path / f"final_{name}", setting="random")
    assert not (tmp_path / f"final_{name}" / "tidy.csv").exists(), "nothing may train"


def test_final_stage_without_any_search_says_run_it_first(tmp_path):
    p = load_preset("smoke")
    methods = dict(p["final_eval"]["methods"])
    methods["eureka"] = dict(methods["eureka"], reward=f"file:{tmp_path}/nowhere/{{setting}}/r.py")
    p["final_eval"] = dict(p["final_eval"], methods=methods)
    with pytest.raises(StageError, match="run the search stage that writes it first") as exc:
        final_eureka.run(p, tmp_path / "final", setting="random")
    assert not isinstance(exc.value, NoValidRewardError)


def test_bad_on_few_valid_is_rejected(server, tmp_path):
    p = _params(server, tmp_path, on_few="maybe")
    with pytest.raises(ValueError, match="eureka.on_few_valid must be 'fail' or 'continue'"):
        eureka.run(p, tmp_path / "e", setting="random")


def test_a_later_winner_clears_the_record(server, tmp_path, monkeypatch):
    """A resumed / re-run search that does find a winner removes the no-winner record."""
    from evonav.search import no_winner

    out = tmp_path / "eureka" / "random"
    no_winner.write_record(out, method="Eureka", stage="eureka", setting="random", text="x",
                           answers=1, failures=[("a", "syntax: bad")], transcript=None)
    no_winner.clear_record(out)
    assert no_winner.record_for(out / "best" / "reward.py") is None


# ----------------------------------------------------------------------------- llm_comparison

def test_llm_comparison_refuses_after_writing_every_row(server, tmp_path, monkeypatch):
    from evonav.data.collect import collect_dataset
    from evonav.stages import llm_comparison as lc
    from tests.test_llm_comparison import _params as lc_params
    from tests.test_llm_comparison import fake_final_eval

    ds = tmp_path / "ds"
    collect_dataset("random", 2, 4).save(ds)
    monkeypatch.setattr(lc, "_final_eval", fake_final_eval)
    runs = [{"label": "useless", "proposer": "openai", "base_url": server.base_url,
             "model": "useless", "max_retries": 0, "max_attempts": 2, "smoke": False},
            {"label": "offline-expert", "proposer": "offline", "offline_library": "expert"}]
    p = lc_params(ds, tmp_path, runs)
    p["stage1"] = dict(p["stage1"], max_repairs=1, on_few_valid="fail")
    with pytest.raises(NoValidRewardError) as exc:
        lc.run(p, tmp_path / "out")
    msg = str(exc.value)
    assert "1 of 2 proposer configuration(s) found no valid reward: useless" in msg
    assert "[useless]" in msg and "valid candidate" in msg and "syntax" in msg
    assert str(tmp_path / "out" / "runs" / "useless" / "stage1" / "llm") in msg
    assert "stage1.on_few_valid: continue" in msg
    t = pd.read_csv(tmp_path / "out" / "llm_comparison.csv").set_index("label")
    assert t.loc["useless", "status"] == lc.NO_VALID
    assert "the useless search found no valid reward (see " in t.loc["useless", "reason"]
    assert t.loc["offline-expert", "status"] == "ok" and t.loc["CrowdNav++", "status"] == "ok"
    # with continue Stage I hands on the seed: the row is made and says what its winner is
    p["stage1"] = dict(p["stage1"], on_few_valid="continue")
    lc.run(p, tmp_path / "out2")
    t = pd.read_csv(tmp_path / "out2" / "llm_comparison.csv").set_index("label")
    assert t.loc["useless", "status"] == "ok"
    assert "the winner is the seed reward, not one the model wrote" in t.loc["useless", "reason"]
    assert not isinstance(t.loc["offline-expert", "reason"], str) or \
        "Stage I found only" not in t.loc["offline-expert", "reason"]
