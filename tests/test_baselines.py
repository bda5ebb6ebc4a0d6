"""Eureka and CARD loops against the local fake LLM server (valid, invalid and failing answers),
with faked trainings / rollouts: best-of selection, message shape, the TPE rule on hand-built
banks, both skip settings, resume, and record -> replay bit for bit."""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
import pytest

from evonav.llm.conversation import make_chat
from evonav.llm.fake_server import Action, FakeChatServer
from evonav.rl.train import TrainResult
from evonav.search import reward_design as rd
from evonav.search.card import CardConfig, CardSearch, tpe_accuracy
from evonav.search.eureka import EurekaConfig, EurekaSearch

TCFG = rd.TrainingConfig(stage="eureka", train_steps=100, human_num=3)


def code(score: float, pref: str = "good", extra: str = "") -> str:
    return ("```python\nimport numpy as np\n\n\ndef compute_reward(inst, traj):\n"
            f"    # SCORE={score} PREF={pref}\n{extra}"
            "    d = float(np.linalg.norm(traj[-1] - inst['robot_goal']))\n"
            "    return -d, {'dist': -d, 'const': 0.1}\n```")


SYNTAX = "```python\ndef compute_reward(inst, traj:\n    return 0.0\n```"
FLOAT_ONLY = "```python\ndef compute_reward(inst, traj):\n    return 0.0\n```"


def fake_train(tcfg, cands, round_dir, ckpt_dir):
    """A training whose success is the SCORE written in the code; FAIL makes it fail."""
    out = {}
    for cid, src in cands:
        if "FAIL" in src:
            r = TrainResult.failed("exception", "line 7: ZeroDivisionError: division by zero",
                                   reward=cid, seed=0)
        elif "SCORE=" not in src:  # what ComponentReward says of a bare float
            r = TrainResult.failed("wrong_type", "compute_reward_terms must return (total, "
                                   "dict of components), got float", reward=cid, seed=0)
        else:
            sc = float(re.search(r"SCORE=([0-9.]+)", src).group(1))
            curve = [{"env_steps": 50.0 * (k + 1), "SR": sc * k / 2, "CR": 1 - sc, "TR": 0.0,
                      "ep_rew_mean": -1.0, "ep_len_mean": 20.0} for k in range(3)]
            comps = [{"env_steps": 10.0 * (k + 1), "episodes": 1.0, "SR": sc, "ep_len": 20.0,
                      "dist": -1.0 + 0.1 * k, "total": -0.9 + 0.1 * k} for k in range(10)]
            r = TrainResult(ok=True, reward=cid, reward_kind="candidate", algo="ppo",
                            policy="p", seed=0, env_steps=tcfg.train_steps, wall_s=1.0,
                            cpu_s=1.0, model_path=f"{round_dir}/{cid}.zip", curve=curve,
                            extra={"components": {"rows": comps, "invalid": 0, "dropped": 0}})
        out[cid] = [r]
    return out


def no_smoke_checker():
    from evonav.llm.checking import make_checker

    return make_checker(smoke=False)


def chat_params(srv: FakeChatServer | None, mode: str = "auto", replay_dir=None) -> dict:
    llm = {"proposer": "openai", "model": "fake-model", "mode": mode, "max_retries": 2,
           "backoff_base_s": 0.01, "backoff_max_s": 0.02, "temperature": 1.0, "seed": 3}
    if srv is not None:
        llm["base_url"] = srv.base_url
    if replay_dir is not None:
        llm["replay_dir"] = str(replay_dir)
    return {"llm": llm, "seed": 0}


# ----------------------------------------------------------------------------- TPE rule

def test_tpe_rule_on_hand_built_banks():
    assert tpe_accuracy([], []) == 1.0
    assert tpe_accuracy([1.0, 2.0], [True, True]) == 1.0      # all success
    assert tpe_accuracy([1.0, 2.0], [False, False]) == 1.0    # all failure
    # successes 3, 1, 5 against the best failure 2: two of three exceed it
    assert tpe_accuracy([3.0, 1.0, 5.0, 2.0, 0.0], [True, True, True, False, False]) == 2 / 3
    # a tie with the best failure does not count as preferred
    assert tpe_accuracy([2.0, 2.0], [True, False]) == 0.0
    with pytest.raises(ValueError):
        tpe_accuracy([1.0], [True, False])


# ----------------------------------------------------------------------------- Eureka

def test_eureka_best_of_and_message_shape(tmp_path):
    answers = iter([code(0.2), code(0.6), SYNTAX,          # iteration 0: best is sample 1
                    code(0.4), FLOAT_ONLY, code(0.9, extra="    # FAIL\n")])
    with FakeChatServer(responder=lambda req: next(answers)) as srv:
        chat = make_chat(chat_params(srv), tmp_path)
        s = EurekaSearch(EurekaConfig(iterations=2, samples=3), TCFG, chat, tmp_path,
                         checker=no_smoke_checker(), train=fake_train)
        best = s.run()
        reqs = list(srv.requests)
    assert [len(r["messages"]) for r in reqs] == [2, 4]
    assert [m["role"] for m in reqs[1]["messages"]] == ["system", "user", "assistant", "user"]
    it0 = s.iterations[0]
    assert it0["best"] == "eu-i00-s01"
    assert reqs[1]["messages"][2]["content"] == it0["samples"][1]["response"]
    fb = reqs[1]["messages"][3]["content"]
    assert "component dist: [" in fb and "Max: " in fb and "Mean: " in fb and "Min: " in fb
    assert "SR=" in fb
    s1 = s.iterations[1]["samples"]
    assert s1[1]["success"] is None and "wrong_type" in s1[1]["error"]
    assert s1[2]["success"] is None and "ZeroDivisionError" in s1[2]["error"]
    # the invalid and failed samples are never ranked; training-time success = max over curve
    assert best["id"] == "eu-i00-s01" and best["success"] == pytest.approx(0.6)
    assert not it0["samples"][2]["valid"] and it0["samples"][2]["success"] is None
    assert len(s.costs) == 5  # trained: 2 + 3 (the failing ones still cost)
    rows = s.history_rows()
    assert sum(r["iteration_best"] for r in rows) == 2


def test_eureka_failures_feed_back_error_text_and_resume(tmp_path):
    answers = iter([SYNTAX, SYNTAX, code(0.3), code(0.1)])
    with FakeChatServer(responder=lambda req: next(answers)) as srv:
        srv.script.append(Action(status=500))  # one server error: retried
        chat = make_chat(chat_params(srv), tmp_path)
        s = EurekaSearch(EurekaConfig(iterations=2, samples=2), TCFG, chat, tmp_path,
                         checker=no_smoke_checker(), train=fake_train)
        s.run()
        msgs = srv.requests[-1]["messages"]
    assert s.iterations[0]["best"] is None
    assert msgs[2]["content"] == SYNTAX and "failed" in msgs[3]["content"]
    assert "syntax" in msgs[3]["content"]
    assert s.best()["id"] == "eu-i01-s00"
    # resume: everything is loaded, nothing is asked or trained again
    chat2 = make_chat(chat_params(None, mode="replay", replay_dir=tmp_path / "llm"), None)
    s2 = EurekaSearch(EurekaConfig(iterations=2, samples=2), TCFG, chat2, tmp_path,
                      checker=no_smoke_checker(), train=lambda *a: pytest.fail("retrained"))
    assert s2.run()["id"] == "eu-i01-s00" and len(s2.costs) == len(s.costs)


def test_eureka_record_then_replay_bit_for_bit(tmp_path):
    answers = iter([code(0.2), code(0.5), code(0.7), SYNTAX])
    with FakeChatServer(responder=lambda req: next(answers)) as srv:
        chat = make_chat(chat_params(srv, mode="record"), tmp_path / "a")
        EurekaSearch(EurekaConfig(iterations=2, samples=2), TCFG, chat, tmp_path / "a",
                     checker=no_smoke_checker(), train=fake_train).run()
    chat = make_chat(chat_params(None, mode="replay", replay_dir=tmp_path / "a" / "llm"), None)
    EurekaSearch(EurekaConfig(iterations=2, samples=2), TCFG, chat, tmp_path / "b",
                 checker=no_smoke_checker(), train=fake_train).run()
    for i in (0, 1):
        a = (tmp_path / "a" / "iterations" / f"i{i:02d}.json").read_bytes()
        b = (tmp_path / "b" / "iterations" / f"i{i:02d}.json").read_bytes()
        assert a.replace(b"/a/", b"/b/") == b


def test_answers_checked_by_the_real_smoke_test(tmp_path):
    """With the sandboxed smoke test, an answer that returns a bare float or raises is invalid
    (and its error is what the loop feeds back)."""
    from evonav.llm.checking import make_checker

    check = make_checker(smoke=True)
    src, err = rd.prepare(code(0.5), check)
    assert err is None and "def compute_reward_terms(" in src
    _, err = rd.prepare(FLOAT_ONLY, check)
    assert err and "(total, components)" in err
    _, err = rd.prepare(code(0.5, extra="    x = 1 / 0\n"), check)
    assert err and "ZeroDivisionError" in err


# ----------------------------------------------------------------------------- CARD

@dataclass
class Rec:
    """The fields of an EpisodeRecord that CARD's feedback reads."""

    outcome: str
    robot_pos: np.ndarray
    robot_goal: np.ndarray
    human_pos: np.ndarray
    human_radius: np.ndarray
    robot_radius: float = 0.3
    dt: float = 0.25

    @property
    def num_steps(self) -> int:
        return len(self.robot_pos) - 1


def rec(outcome: str, T: int = 6) -> Rec:
    return Rec(outcome, np.linspace([0, 0], [1, 1], T + 1), np.array([1.0, 1.0]),
               np.ones((T + 1, 2, 2)) * 5, np.full((T + 1, 2), 0.3))


def fake_rollouts(tcfg, model_path, n, folder):
    return [rec("success"), rec("success"), rec("collision"), rec("timeout")][:n]


def fake_score(source, records):
    """PREF=good: successes score 1, failures 0 (TPE passes); PREF=bad: the reverse."""
    good = "PREF=good" in source
    return [np.full(r.num_steps, 1.0 if (r.outcome == "success") == good else 0.0)
            for r in records], None


@pytest.mark.parametrize("skip", [True, False])
def test_card_loop_tpe_and_skip_settings(tmp_path, skip):
    answers = iter([code(0.5), SYNTAX, code(0.8, "bad"), code(0.3, "good")])
    with FakeChatServer(responder=lambda req: next(answers)) as srv:
        chat = make_chat(chat_params(srv), tmp_path)
        cfg = CardConfig(iterations=3, bank_episodes=4, skip_training_on_tpe_fail=skip)
        s = CardSearch(cfg, TCFG, chat, tmp_path, checker=no_smoke_checker(),
                       train=fake_train, rollouts=fake_rollouts, score=fake_score)
        best = s.run()
        reqs = list(srv.requests)
    # cumulative history: 2, then +2 per answer (the repair turn included)
    assert [len(r["messages"]) for r in reqs] == [2, 4, 6, 8]
    it0, it1, it2 = s.iterations
    assert it0["trained"] and it0["tpe"]["passed"] and it0["banked"] == 4
    assert it0["success"] == 0.5  # 2 of the 4 rollouts succeed
    assert it1["tries"] == 2 and it1["tpe"]["accuracy"] == 0.0 and not it1["tpe"]["passed"]
    assert it1["trained"] is (not skip)
    pref = reqs[3]["messages"][-1]["content"]
    assert "0%" in pref and "scores lowest" in pref and ("collision" in pref or "timeout" in pref)
    assert it1["banked"] == 0  # a failed TPE never extends the bank
    assert it2["tpe"]["passed"] and it2["trained"] and len(s.bank) == 8
    assert "Highest return" in reqs[3]["messages"][3]["content"]  # process + trajectory feedback
    assert len(s.costs) == (2 if skip else 3)
    if skip:
        assert it1["success"] is None and best["id"] == "cd-i00"
    else:
        assert it1["success"] == 0.5
    # resume loads everything (bank included) without asking or training
    chat2 = make_chat(chat_params(None, mode="replay", replay_dir=tmp_path / "llm"), None)
    s2 = CardSearch(cfg, TCFG, chat2, tmp_path, checker=no_smoke_checker(),
                    train=lambda *a: pytest.fail("retrained"), rollouts=fake_rollouts,
                    score=fake_score)
    assert s2.run()["id"] == best["id"] and len(s2.bank) == 8 and s2.history == s.history


def test_card_tpe_scoring_error_is_a_failure(tmp_path):
    answers = iter([code(0.5), code(0.9)])

    def score(source, records):
        return ([], "exception: line 3: ValueError: boom") if "0.9" in source else \
            fake_score(source, records)
    with FakeChatServer(responder=lambda req: next(answers)) as srv:
        chat = make_chat(chat_params(srv), tmp_path)
        s = CardSearch(CardConfig(iterations=2, bank_episodes=4), TCFG, chat, tmp_path,
                       checker=no_smoke_checker(), train=fake_train, rollouts=fake_rollouts,
                       score=score)
        s.run()
    it1 = s.iterations[1]
    assert not it1["trained"] and it1["success"] is None and "boom" in it1["feedback"]


def test_offline_designer_answers_are_deterministic_and_valid(tmp_path):
    from evonav.llm.offline.reward_design import parse_components

    p = {"llm": {"proposer": "offline"}, "seed": 0}
    a = make_chat(p, tmp_path / "a").ask([("system", "s"), ("user", "u")], 3, key=1)
    b = make_chat(p, tmp_path / "b").ask([("system", "s"), ("user", "u")], 3, key=1)
    assert [c.text for c in a] == [c.text for c in b] and len({c.text for c in a}) == 3
    src, err = rd.prepare(a[0].text, no_smoke_checker())
    assert err is None
    block = re.search(r"```python\n(.*?)```", a[0].text, re.S).group(1)
    assert parse_components(block) is not None
    follow = make_chat(p, None).ask([("system", "s"), ("user", "u"), ("assistant", a[0].text),
                                     ("user", "SR=0.1 CR=0.8 TR=0.1")], 3, key=2)
    assert all("safety" in c.text.split("```")[0] for c in follow)
    assert len({c.text for c in follow}) == 3  # the K samples of a refinement differ


@pytest.mark.parametrize("name", ["smoke", "laptop", "workstation", "paper"])
def test_every_preset_builds_both_baselines(name):
    from evonav.params import load_preset
    from evonav.rl.policies import get_policy_config
    from evonav.rl.train import get_algo_config
    from evonav.sim.config import SimConfig
    from evonav.stages import card, eureka

    p = load_preset(name)
    eureka.config_from_params(p)
    card.config_from_params(p)
    for stage in ("eureka", "card"):
        for setting in p["settings"]:
            t = rd.training_config(p, stage, setting)
            assert get_algo_config(t.algo).algo == get_policy_config(t.policy).algo
            assert t.train_steps == p["stage3"]["train_steps"]  # Stage III's budget
            SimConfig.from_dict(t.sim_dict())


def test_paper_preset_pins_the_published_protocols():
    from evonav.params import load_preset
    from evonav.stages import card, eureka

    p = load_preset("paper")
    # search.budget: published = the published protocols, as the eureka / card groups state them
    pub = {**p, "search": {**p["search"], "budget": "published"}}
    e, c = eureka.config_from_params(pub), card.config_from_params(pub)
    assert (e.iterations, e.samples, e.last_samples, c.iterations) == (5, 16, None, 10)
    assert (c.threshold, c.bank_episodes, c.skip_training_on_tpe_fail) == (0.8, 100, True)
    # the preset's default, an equal budget: 25 trainings of K3 x 3 seeds each (16 + 9 samples)
    e, c = eureka.config_from_params(p), card.config_from_params(p)
    assert (e.iterations, e.samples, e.last_samples, c.iterations) == (2, 16, 9, 25)


def test_training_success_reads_tenths_not_curve_rows():
    """The max over the tenth-of-training windows, not over the (noisier) curve rows."""
    comps = [{"env_steps": 10.0 * k, "SR": v} for k, v in enumerate([0.0, 0.1, 0.2, float("nan")])]
    r = TrainResult(ok=True, reward="c", reward_kind="candidate", algo="ppo", policy="p", seed=0,
                    curve=[{"SR": 1.0}, {"SR": 0.0}], extra={"components": {"rows": comps}})
    assert rd.training_success([r]) == pytest.approx(0.2)
    r.extra = {}
    assert rd.training_success([r]) == 1.0  # without component windows: the curve
    r.ok = False
    assert rd.training_success([r]) is None
