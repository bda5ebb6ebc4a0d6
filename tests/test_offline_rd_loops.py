"""The Eureka and CARD loops with the offline designer (trainings and rollouts faked): each
loop's feedback reaches the designer's rules, and the iteration files record what was read,
which rule fired and the edits (issue 26, item 1b)."""

from __future__ import annotations

import json

import numpy as np

from evonav.llm.conversation import make_chat
from evonav.llm.offline.reward_design import RD_TAG
from evonav.rl.train import TrainResult
from evonav.search import reward_design as rd
from evonav.search.card import CardConfig, CardSearch
from evonav.search.eureka import EurekaConfig, EurekaSearch
from tests.test_baselines import TCFG, no_smoke_checker, rec

OFFLINE = {"llm": {"proposer": "offline"}, "seed": 0}


def terms_of(src: str) -> list[str]:
    line = next(x for x in src.splitlines() if x.startswith(RD_TAG))
    return sorted(json.loads(line[len(RD_TAG):])["terms"])


def dominant_train(tcfg, cands, round_dir, ckpt_dir):
    """Trainings whose reflection shows the first (sorted) component 100x the others."""
    out = {}
    for cid, src in cands:
        names = terms_of(src)
        rows = [{"env_steps": 10.0 * (k + 1), "episodes": 2.0, "SR": 0.1 * k, "ep_len": 30.0,
                 **{n: (50.0 if i == 0 else 0.5) + 0.01 * k * (i + 1)
                    for i, n in enumerate(names)}, "total": 1.0} for k in range(10)]
        out[cid] = [TrainResult(ok=True, reward=cid, reward_kind="candidate", algo="ppo",
                                policy="p", seed=0, env_steps=tcfg.train_steps, wall_s=1.0,
                                cpu_s=1.0, model_path=f"{round_dir}/{cid}.zip",
                                curve=[{"env_steps": 100.0, "SR": 0.6, "CR": 0.2, "TR": 0.2}],
                                extra={"components": {"rows": rows, "invalid": 0,
                                                      "dropped": 0}})]
    return out


def test_eureka_loop_feeds_component_statistics_to_the_designer(tmp_path):
    chat = make_chat(OFFLINE, tmp_path)
    s = EurekaSearch(EurekaConfig(iterations=2, samples=3), TCFG, chat, tmp_path,
                     checker=no_smoke_checker(), train=dominant_train)
    s.run()
    it0, it1 = s.iterations
    assert all(x["offline_edit"]["rules"][0]["rule"] == "fresh" for x in it0["samples"])
    best = next(x for x in it0["samples"] if x["id"] == it0["best"])
    top = terms_of(best["source"])[0]
    for x in it1["samples"]:
        r = x["offline_edit"]
        assert r["method"] == "eureka" and r["feedback"] == "component statistics"
        assert r["rules"][0] == {**r["rules"][0], "rule": "dominant", "term": top}
    saved = json.loads((tmp_path / "iterations" / "i01.json").read_text())
    assert saved["samples"][0]["offline_edit"] == it1["samples"][0]["offline_edit"]


def collision_rollouts(tcfg, model_path, n, folder):
    return [rec("success"), rec("collision", T=12)][:n]


def prefers_collisions(source, records):
    """Until the collision penalty reaches 30 the reward scores the collision above the
    success (TPE fails); afterwards successes score higher."""
    line = next(x for x in source.splitlines() if x.startswith(RD_TAG))
    w = json.loads(line[len(RD_TAG):])["terms"].get("collision_penalty", {}).get("w", 0.0)
    good = w >= 30.0
    return [np.full(r.num_steps, 1.0 if (r.outcome == "success") == good else 0.0)
            for r in records], None


def test_card_loop_preference_feedback_drives_the_collision_edit(tmp_path):
    chat = make_chat(OFFLINE, tmp_path)
    s = CardSearch(CardConfig(iterations=5, bank_episodes=2), TCFG, chat, tmp_path,
                   checker=no_smoke_checker(), train=dominant_train,
                   rollouts=collision_rollouts, score=prefers_collisions)
    s.run()
    recs = [it["offline_edit"] for it in s.iterations]
    assert recs[0]["rules"][0]["rule"] == "fresh" and recs[1]["method"] == "card"
    # iteration 0 trained; its process feedback was read: the collision has the highest return
    assert recs[1]["feedback"] == "process and trajectories"
    assert recs[1]["rules"][0]["rule"] == "prefers_collision"
    passed = [bool(it["tpe"]["passed"]) for it in s.iterations]
    assert passed == [True, False, False, False, True]
    # each failed TPE (preference feedback) makes the next answer raise the collision penalty,
    # until the reward prefers the success and TPE passes
    w = []
    for k in range(2, 5):
        assert recs[k]["feedback"] == "trajectory preference"
        assert [r["rule"] for r in recs[k]["rules"]] == ["prefers_collision"]
        w.append(json.loads(s.iterations[k]["source"].splitlines()[0][len(RD_TAG):])
                 ["terms"]["collision_penalty"]["w"])
    assert w == sorted(w) and w[-1] >= 30.0 > w[-2]
    assert rd.designer_record(s.iterations[1]["response"]) == {"offline_edit": recs[1]}
