"""The offline designer reads each reward-design method's own feedback (issue 26, item 1b):
Eureka's component statistics, CARD's trajectories and preferences. Feedback texts are made by
the loops' own code (``stats_text``, ``CardSearch._process_text`` / ``_preference_text``), so
a changed template breaks these tests instead of silently hiding the feedback from the rules."""

from __future__ import annotations

import json
import random
import re
from types import SimpleNamespace as NS

import numpy as np
import pytest

from evonav.llm import rd_prompts as P
from evonav.llm.offline import rd_feedback as rdf
from evonav.llm.offline.genome import Genome
from evonav.llm.offline.reward_design import (OFFLINE_RD_MODEL, answer, decide, edit_record,
                                              emit_components, parse_components)
from evonav.search import reward_design as rd
from evonav.search.card import CardConfig, CardSearch
from tests.test_baselines import TCFG, rec

EUREKA = [("system", P.SYSTEM.substitute()), ("user", "task")]
CARD = [("system", P.CARD_SYSTEM.substitute()), ("user", "task")]


def genome() -> Genome:
    g = Genome(override=False)
    for t in ("goal_progress", "success_bonus", "collision_penalty", "safety_linear",
              "time_cost"):
        g.add(t)
    return g


def reply(g: Genome) -> str:
    return f"Here it is.\n\n```python\n{emit_components(g)}```\n"


def eureka_text(rows, rates=None) -> str:
    r = NS(ok=True, extra={"components": {"rows": rows}},
           curve=[{"SR": 0.5, "CR": 0.1, "TR": 0.1, **(rates or {})}])
    return P.EUREKA_FEEDBACK.substitute(steps=1000, stats=rd.stats_text([r]),
                                        rates=rd.rates_line(rd.final_rates([r])))


def windows(n=10, sr=lambda k: 0.1 * k, **comps) -> list[dict]:
    """n component windows; each keyword is a function of the window index."""
    return [{"env_steps": 100.0 * (k + 1), "episodes": 4.0, "SR": sr(k), "ep_len": 40.0,
             **{c: f(k) for c, f in comps.items()}, "total": -0.1} for k in range(n)]


BASE = dict(goal_progress=lambda k: 0.2 + 0.02 * k, success_bonus=lambda k: 0.05 * k,
            collision_penalty=lambda k: -0.3 + 0.02 * k, safety_linear=lambda k: -0.05 + 0.004 * k,
            time_cost=lambda k: -0.01 + 0.0005 * (k % 3))


def ask(convo, g, feedback, seed=0):
    msgs = tuple(convo) + (("assistant", reply(g)), ("user", feedback))
    g2, record = decide(msgs, random.Random(seed))
    return g2, record


def rules(record) -> list[str]:
    return [r["rule"] for r in record["rules"]]


# ----------------------------------------------------------------------------- parsing

def test_parsers_read_the_loops_own_texts():
    text = eureka_text(windows(**BASE))
    fe = rdf.parse_eureka(text)
    assert set(fe.components) == set(BASE) and len(fe.success) == 10
    assert fe.components["goal_progress"][3] == pytest.approx(0.26)
    assert fe.rates == {"SR": 0.5, "CR": 0.1, "TR": 0.1}
    assert rdf.parse_card(text) is None and rdf.parse_eureka("SR=0.1 CR=0.2 TR=0.3") is None
    s = CardSearch(CardConfig(), TCFG, NS(model="m"), "/tmp/unused")
    r = NS(ok=True, extra={"components": {"rows": windows(**BASE)}},
           curve=[{"SR": 0.5, "CR": 0.3, "TR": 0.2}])
    proc = rdf.parse_card(s._process_text([r], [rec("success"), rec("collision", T=12)],
                                          [np.ones(6), np.zeros(12)]))
    assert proc.kind == "process" and proc.best.outcome == "success"
    assert proc.worst.outcome == "collision" and proc.rates["CR"] == 0.3
    assert len(proc.success_points) == 5 and proc.best.progress > 1.0
    s.bank = [rec("success"), rec("timeout", T=12)]
    s.score = lambda src, rs: ([np.zeros(6), np.ones(12)], None)
    pref = rdf.parse_card(s._preference_text(s._tpe("x"), False))
    assert pref.kind == "preference" and pref.accuracy == 0.0 and pref.threshold == 0.8
    assert pref.high_failure.outcome == "timeout" and pref.low_success.outcome == "success"
    assert pref.n_success == 1 and pref.n_failure == 1 and len(pref.high_failure.steps) >= 2
    assert rdf.method_of(EUREKA) == "eureka" and rdf.method_of(CARD) == "card"
    assert rdf.method_of([("system", "s")]) is None


# ----------------------------------------------------------------------------- Eureka rules

def test_eureka_dominant_component_is_scaled_down():
    big = dict(BASE, goal_progress=lambda k: 5.0 + 0.1 * k)
    g0 = genome()
    g, record = ask(EUREKA, g0, eureka_text(windows(**big)))
    assert record["method"] == "eureka" and record["feedback"] == "component statistics"
    assert rules(record)[0] == "dominant" and record["rules"][0]["term"] == "goal_progress"
    assert g.terms["goal_progress"]["w"] < g0.terms["goal_progress"]["w"]
    # without the dominance the same reflection does not fire the rule
    _, r2 = ask(EUREKA, g0, eureka_text(windows(**BASE)))
    assert "dominant" not in rules(r2)


def test_eureka_flat_components_dropped_or_rescaled():
    g0 = genome()
    never = dict(BASE, safety_linear=lambda k: 0.0)
    g, record = ask(EUREKA, g0, eureka_text(windows(**never)))
    assert "flat" in rules(record) and "safety_linear" not in g.terms
    const = dict(BASE, time_cost=lambda k: -0.01)
    g, record = ask(EUREKA, g0, eureka_text(windows(**const)))
    r = next(x for x in record["rules"] if x["rule"] == "flat")
    assert r["term"] == "time_cost" and g.terms["time_cost"]["w"] == pytest.approx(0.015)
    # terminal terms are event counts: a collision penalty that never fired is kept
    quiet = dict(BASE, collision_penalty=lambda k: 0.0)
    g, record = ask(EUREKA, g0, eureka_text(windows(**quiet)))
    assert "collision_penalty" in g.terms and "flat" not in rules(record)


def test_eureka_component_against_success_is_weakened_unless_collisions():
    g0 = genome()
    against = dict(BASE, safety_linear=lambda k: -0.01 - 0.02 * k)
    g, record = ask(EUREKA, g0, eureka_text(windows(**against), {"CR": 0.02}))
    r = next(x for x in record["rules"] if x["rule"] == "against_success")
    assert r["term"] == "safety_linear"
    assert g.terms["safety_linear"]["w"] == pytest.approx(0.7 * g0.terms["safety_linear"]["w"])
    _, record = ask(EUREKA, g0, eureka_text(windows(**against), {"CR": 0.3}))
    assert "against_success" not in rules(record)
    # noisy: r = -0.75 fires the rule, r = -0.55 does not
    wobble = (1, -1, 1, -1, 1, -1, 1, -1, 1, -1)
    for slope, fires in ((0.01, True), (0.005, False)):
        noisy = dict(BASE, safety_linear=lambda k, a=slope: -0.05 - a * k + 0.03 * wobble[k])
        _, record = ask(EUREKA, g0, eureka_text(windows(**noisy), {"CR": 0.02}))
        assert ("against_success" in rules(record)) is fires, (slope, record["rules"])


def test_eureka_zero_success_rewrites_and_no_statistics_falls_back():
    g0 = genome()
    g, record = ask(EUREKA, g0, eureka_text(windows(sr=lambda k: 0.0, **BASE)))
    assert rules(record) == ["rewrite"] and emit_components(g) != emit_components(g0)
    # a reflection without component windows: the outcome-rates line, as before
    text = P.EUREKA_FEEDBACK.substitute(steps=10, stats="(no statistics: no training window "
                                        "completed)", rates="Outcome rates in the last window "
                                        "of training: SR=0.100 CR=0.800 TR=0.100")
    g, record = ask(EUREKA, g0, text)
    assert rules(record) == ["rates"] and "safety" in record["rules"][0]["why"]
    assert record["feedback"] == "outcome rates"
    assert g.terms["collision_penalty"]["w"] > g0.terms["collision_penalty"]["w"]


def test_eureka_samples_differ_but_keep_the_rule_edit():
    big = dict(BASE, goal_progress=lambda k: 5.0 + 0.1 * k)
    msgs = tuple(EUREKA) + (("assistant", reply(genome())), ("user", eureka_text(windows(**big))))
    outs = [decide(msgs, random.Random(s)) for s in range(6)]
    codes = {emit_components(g) for g, _ in outs}
    assert len(codes) == 6
    assert len({g.terms["goal_progress"]["w"] for g, _ in outs}) == 1
    # the same conversation and seed: the same answer
    assert answer(msgs, random.Random(3)) == answer(msgs, random.Random(3))


# ----------------------------------------------------------------------------- CARD rules

def card_search(bank, scores):
    s = CardSearch(CardConfig(), TCFG, NS(model="m"), "/tmp/unused")
    s.bank = bank
    s.score = lambda src, rs: (scores, None)
    return s


@pytest.mark.parametrize("outcome", ["collision", "timeout"])
def test_card_preference_targets_the_failure_the_reward_prefers(outcome):
    s = card_search([rec("success"), rec(outcome, T=12)], [np.zeros(6), np.ones(12)])
    text = s._preference_text(s._tpe("x"), False)
    g0 = genome()
    g, record = ask(CARD, g0, text)
    assert record["feedback"] == "trajectory preference"
    assert rules(record) == [f"prefers_{outcome}"]
    if outcome == "collision":
        assert g.terms["collision_penalty"]["w"] == pytest.approx(30.0)
        assert g.terms["safety_linear"]["w"] > g0.terms["safety_linear"]["w"]
        assert g.terms["goal_progress"] == g0.terms["goal_progress"]
    else:
        assert g.terms["success_bonus"]["w"] == pytest.approx(15.0)
        assert "timeout_penalty" in g.terms
        assert g.terms["goal_progress"]["w"] > g0.terms["goal_progress"]["w"]
        assert g.terms["collision_penalty"] == g0.terms["collision_penalty"]


def process_text(recs, returns, rates):
    s = CardSearch(CardConfig(), TCFG, NS(model="m"), "/tmp/unused")
    r = NS(ok=True, extra={"components": {"rows": windows(**BASE)}}, curve=[rates])
    return s._process_text([r], recs, [np.full(x.num_steps, v / x.num_steps)
                                       for x, v in zip(recs, returns)])


def test_card_process_feedback_rules():
    g0 = genome()
    ok = {"SR": 0.95, "CR": 0.02, "TR": 0.03}
    # a collision has the highest return: the reward prefers it
    g, record = ask(CARD, g0, process_text([rec("collision"), rec("success")], [5, 1], ok))
    assert rules(record)[0] == "prefers_collision"
    # collisions dominate the trained policy's failures: strengthen safety
    g, record = ask(CARD, g0, process_text([rec("success"), rec("collision")], [5, 1],
                                           {"SR": 0.5, "CR": 0.4, "TR": 0.1}))
    assert rules(record) == ["failure_mode"] and "collisions" in record["rules"][0]["why"]
    assert g.terms["safety_linear"]["w"] > g0.terms["safety_linear"]["w"]
    # timeouts dominate: strengthen progress
    g, record = ask(CARD, g0, process_text([rec("success"), rec("timeout")], [5, 1],
                                           {"SR": 0.5, "CR": 0.1, "TR": 0.4}))
    assert rules(record) == ["failure_mode"] and "timeouts" in record["rules"][0]["why"]
    assert g.terms["goal_progress"]["w"] > g0.terms["goal_progress"]["w"]
    # a success has the lowest return far from people: efficiency costs are cut
    g, record = ask(CARD, g0, process_text([rec("success"), rec("success")], [5, 1], ok))
    assert rules(record) == ["punishes_success"]
    assert g.terms["time_cost"]["w"] < g0.terms["time_cost"]["w"]
    # nothing to fix only when no rule applies
    g, record = ask(CARD, g0, process_text([rec("success"), rec("collision")], [5, 1], ok))
    assert rules(record) == ["polish"] and emit_components(g) != emit_components(g0)


# ----------------------------------------------------------------------------- record, cache

def test_answer_carries_its_record_and_unknown_conversations_fall_back():
    msgs = tuple(EUREKA) + (("assistant", reply(genome())),
                            ("user", eureka_text(windows(**dict(BASE, time_cost=lambda k: -0.01))))
                            )
    text, why = answer(msgs, random.Random(0))
    rec_ = edit_record(text)
    assert rec_["designer"] == OFFLINE_RD_MODEL and rec_["method"] == "eureka"
    assert rec_["read"]["windows"] == 10 and rec_["edits"] and "flat" in why
    assert parse_components(re.search(r"```python\n(.*?)```", text, re.S).group(1)) is not None
    assert rd.designer_record(text) == {"offline_edit": rec_}
    assert rd.designer_record("```python\nx = 1\n```") == {} and edit_record("no") is None
    # no method prompt: today's behaviour (rates line, or a random edit), recorded as such
    _, r = decide((("system", "s"), ("assistant", reply(genome())),
                   ("user", "SR=0.1 CR=0.8 TR=0.1")), random.Random(0))
    assert r["method"] is None and rules(r) == ["rates"] and r["feedback"] == "outcome rates"
    _, r = decide((("system", "s"), ("user", "u")), random.Random(0))
    assert rules(r) == ["fresh"] and r["feedback"] == "none"
    err = P.EXEC_ERROR.substitute(error="exception: line 7: ZeroDivisionError")
    g0 = genome()
    g, r = ask(CARD, g0, err)
    assert rules(r) == ["fresh"] and r["feedback"] == "execution error"
    assert emit_components(g) != emit_components(g0)
    assert json.loads(json.dumps(r)) == r


def test_stale_recorded_answers_of_another_designer_version_are_not_replayed(tmp_path):
    from evonav.llm.chat import ChatRequest
    from evonav.llm.conversation import make_chat
    from evonav.llm.errors import ReplayMissError
    from evonav.llm.record import ExchangeStore, RecordedBackend
    from evonav.llm.usage import UsageLedger
    from evonav.llm.offline.reward_design import OfflineRewardDesigner

    msgs = [("system", "s"), ("user", "u")]
    chat = make_chat({"llm": {"proposer": "offline"}, "seed": 0}, tmp_path)
    old = RecordedBackend(ExchangeStore(tmp_path / "llm", "record"), OfflineRewardDesigner(0),
                          UsageLedger(), name="offline", model="evonav-offline-rd-2")
    old.complete(ChatRequest.of(msgs, "evonav-offline-rd-2", temperature=chat.temperature,
                                top_p=chat.top_p, max_tokens=chat.max_tokens, seed=1), 1)
    replay = make_chat({"llm": {"proposer": "offline", "mode": "replay",
                                "replay_dir": str(tmp_path / "llm")}, "seed": 0}, None)
    assert replay.model == OFFLINE_RD_MODEL != "evonav-offline-rd-2"
    with pytest.raises(ReplayMissError):
        replay.ask(msgs, 1, key=1)
