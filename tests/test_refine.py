"""The Stage II/III refinement loop with injected training/evaluation (fast, deterministic), plus
the real default_evaluate/default_train path through one tiny training."""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field

import pytest

from evonav.llm.factory import make_proposer
from evonav.rewards.builtin import SEED_REWARD_SOURCE
from evonav.search.population import Individual
from evonav.search.refine import RefineConfig, RefineSearch, focus_note, training_tasks


@dataclass
class FakeRun:
    seed: int
    ok: bool = True
    env_steps: int = 100
    wall_s: float = 1.0
    cpu_s: float = 1.0
    device: str = "cpu"
    model_path: str | None = "m.zip"
    failure: dict | None = None
    curve: list = field(default_factory=list)

    def to_dict(self):
        return {"seed": self.seed, "ok": self.ok, "model_path": self.model_path}


def _weight(src: str) -> float:
    nums = [float(x) for x in re.findall(r"\d+\.\d+", src)]
    return sum(nums) % 1.0


class FakeTrainer:
    """'Trains' by hashing the code; a source containing FAIL fails with a typed error."""

    def __init__(self):
        self.calls = 0

    def __call__(self, cfg, pop, round_dir, ckpt):
        self.calls += 1
        out = {}
        for ind in pop:
            if "FAIL" in ind.source:
                out[ind.id] = [FakeRun(s, ok=False, model_path=None,
                                       failure={"kind": "exception", "message": "boom"})
                               for s in cfg.train_seeds]
            else:
                out[ind.id] = [FakeRun(s) for s in cfg.train_seeds]
        return out


def fake_evaluate(cfg, ind, runs, folder):
    w = _weight(ind.source)
    return {"SR": w, "CR": 1 - w, "TR": 0.0, "NT": 20.0, "PL": 10.0, "ITR": 5.0, "SD": 0.4}, []


def _initial(n=3):
    pop = [Individual(id=f"s1-c{k}", generation=0, source=SEED_REWARD_SOURCE.replace("10.0", f"{10 + k}.5"),
                      func_name="compute_reward", operation="initial") for k in range(n)]
    pop.append(Individual(id="s1-bad", generation=0, source="# FAIL\n" + SEED_REWARD_SOURCE,
                          func_name="compute_reward", operation="initial"))
    return pop


#: The rule before keep_rule existed (every measured version ranked); tests/test_refine_keep.py
#: covers the default paired_se rule.
CFG = RefineConfig(stage="stage2", rounds=3, train_steps=100, eval_episodes=2, train_seeds=(0, 1),
                   keep_rule="revert_z")


def _search(tmp_path, trainer=None, killer_round=None):
    prop = make_proposer({"seed": 0, "llm": {"proposer": "offline"}}, tmp_path)
    trainer = trainer or FakeTrainer()

    def train(cfg, pop, rd, ck):
        if killer_round is not None and rd.name == f"g{killer_round:02d}":
            raise KeyboardInterrupt("killed")
        return trainer(cfg, pop, rd, ck)

    return RefineSearch(CFG, prop, _initial(), tmp_path, train=train, evaluate=fake_evaluate)


def test_rounds_refine_and_rank(tmp_path):
    s = _search(tmp_path)
    final, ranking = s.run()
    hist = s.history_table()
    assert len(s.rounds) == 3 and len(hist) == 3 * 4
    measured = {i.id for i in s.all_versions() if not i.failed}
    assert set(ranking.order) == measured, "the ranking covers every measured version"
    assert len(measured) > len(s.rounds[-1])
    bad = [i for i in s.rounds[0] if i.id.endswith("c03")][0]
    assert bad.failed and bad.failure["kind"] == "exception" and bad.metrics is None
    # the refinement changed code of at least one lineage, and ids follow rounds
    assert any(a.source != b.source for a, b in zip(s.rounds[0], s.rounds[1]))
    assert all(i.id.startswith("s2-r02") for i in s.rounds[-1])
    assert len(s.costs) <= 3 * 4 * 2
    assert ranking.order == tuple(i.id for i in final if not i.failed)


def test_failed_training_is_never_ranked_as_measured(tmp_path):
    cfg = RefineConfig(stage="stage2", rounds=1, train_steps=100, eval_episodes=2)
    prop = make_proposer({"seed": 0, "llm": {"proposer": "offline"}}, tmp_path)
    s = RefineSearch(cfg, prop, _initial(2), tmp_path, train=FakeTrainer(), evaluate=fake_evaluate)
    final, ranking = s.run()
    assert final[-1].id == "s2-r00-c02" and final[-1].failed and final[-1].metrics is None
    assert "s2-r00-c02" not in ranking.order


def test_killed_stage_resumes_to_the_same_ranking(tmp_path):
    ref_final, ref_rank = _search(tmp_path / "ref").run()
    with pytest.raises(KeyboardInterrupt):
        _search(tmp_path / "k", killer_round=2).run()
    assert (tmp_path / "k" / "rounds" / "g01" / "round.json").exists()
    trainer = FakeTrainer()
    s = _search(tmp_path / "k", trainer=trainer)
    final, rank = s.run()
    assert trainer.calls == 1, "only the unfinished round trains again"
    assert rank.order == ref_rank.order
    assert [i.source for i in final] == [i.source for i in ref_final]


def test_focus_note_targets_the_weak_dimension():
    pop = [{"SR": 0.8, "CR": 0.05, "TR": 0.05, "ITR": 3.0}, {"SR": 0.5, "CR": 0.4, "TR": 0.1, "ITR": 9.0}]
    assert "collision" in focus_note(pop[1], pop)
    assert "timeout" in focus_note({"SR": 0.5, "CR": 0.0, "TR": 0.5, "ITR": 1.0}, pop)
    assert "crashed" in focus_note({"failed": 1.0}, pop)


def test_training_tasks_carry_the_candidate(tmp_path):
    tasks = training_tasks(CFG, _initial(1), tmp_path)
    assert [t.task_id for t in tasks] == ["s1-c0-seed0", "s1-c0-seed1", "s1-bad-seed0", "s1-bad-seed1"]
    assert tasks[0].reward["kind"] == "candidate" and tasks[0].reward["source"] == SEED_REWARD_SOURCE.replace("10.0", "10.5")


def test_real_training_and_evaluation(tmp_path):
    """One tiny real Stage II round: worker-process training with a sandboxed candidate, then
    evaluation on the stage2 manifest."""
    cfg = RefineConfig(stage="stage2", rounds=1, train_steps=200, eval_episodes=2, horizon_steps=20,
                       train_seeds=(0,), workers=1, timeout_s=300)
    prop = make_proposer({"seed": 0, "llm": {"proposer": "offline"}}, tmp_path)
    init = [Individual(id="seed", generation=0, source=SEED_REWARD_SOURCE, func_name="compute_reward",
                       operation="initial")]
    final, ranking = RefineSearch(cfg, prop, init, tmp_path).run()
    m = final[0].metrics
    assert set(m) >= {"SR", "CR", "TR", "NT", "PL", "ITR", "SD"}
    assert 0.0 <= m["SR"] <= 1.0 and abs(m["SR"] + m["CR"] + m["TR"] - 1.0) < 1e-9
    ev = json.loads((tmp_path / "rounds" / "g00" / "s2-r00-c00" / "eval.json").read_text())
    assert ev["metrics"] == m
    # Stage II's default counts outcomes at the full episode length past T_short (20 steps here)
    import pandas as pd

    ep = pd.read_csv(tmp_path / "rounds" / "g00" / "s2-r00-c00" / "episodes.csv")
    assert {"cut", "outcome_full", "steps_full"} <= set(ep.columns)
    assert (ep["steps"] <= 20).all() and (ep["steps_full"] >= ep["steps"]).all()
    assert m["CUT"] == pytest.approx(float(ep["cut"].mean()))
    assert m["SR"] == pytest.approx(float((ep["outcome_full"] == "success").mean()))
    assert final[0].extra["scores"]["score"] and final[0].extra["keep"]["decision"] == "initial"


@pytest.mark.ray
@pytest.mark.slow  # the default run trains a Stage III round on Ray in tests/test_ray_cluster.py
def test_stage2_round_on_local_ray(tmp_path):
    """A small Stage II round whose trainings run as Ray tasks on a local instance."""
    pytest.importorskip("ray")
    cfg = RefineConfig(stage="stage2", rounds=1, train_steps=200, eval_episodes=2, horizon_steps=20,
                       train_seeds=(0,), workers=2, timeout_s=300, backend="ray")
    prop = make_proposer({"seed": 0, "llm": {"proposer": "offline"}}, tmp_path)
    init = [Individual(id=f"c{k}", generation=0, source=SEED_REWARD_SOURCE, func_name="compute_reward",
                       operation="initial") for k in range(2)]
    final, ranking = RefineSearch(cfg, prop, init, tmp_path).run()
    assert len(final) == 2 and all(i.metrics and not i.failed for i in final)
    assert len(list((tmp_path / "checkpoints").glob("*.json"))) == 2


def test_clones_never_cost_a_training(tmp_path):
    seen = []

    def train(cfg, pop, rd, ck):
        seen.extend(i.id for i in pop)
        return FakeTrainer()(cfg, pop, rd, ck)

    init = _initial(2)
    init.insert(1, Individual(id="s1-dup", generation=0, source=init[0].source,
                              func_name="compute_reward", operation="initial"))
    cfg = RefineConfig(stage="stage2", rounds=1, train_steps=100, eval_episodes=2)
    prop = make_proposer({"seed": 0, "llm": {"proposer": "offline"}}, tmp_path)
    s = RefineSearch(cfg, prop, init, tmp_path, train=train, evaluate=fake_evaluate)
    final, _ = s.run()
    assert "s2-r00-c01" not in seen and len(seen) == 3
    dup = [i for i in s.rounds[0] if i.id == "s2-r00-c01"][0]
    assert dup.extra["same_code_as"] == "s2-r00-c00" and dup.metrics == s.rounds[0][0].metrics


class ScriptedRefiner:
    """Refines by appending a numbered comment; records the feedback it was given."""

    name = "scripted"

    def __init__(self):
        self.calls = []

    def refine(self, cand, feedback, *, context):
        from evonav.llm.base import Proposal

        self.calls.append((cand.id, feedback))
        k = len(self.calls)
        return Proposal(source=cand.source + f"\n# edit {k}\n", func_name="compute_reward",
                        operation="refine", parents=(cand.id,), notes=f"edit {k}",
                        proposer=self.name)

    def rank(self, cands, metrics, *, context):
        from evonav.llm.base import Ranking, fallback_order

        return Ranking(order=fallback_order([c.id for c in cands], list(metrics)))


def test_refinement_reverts_a_worse_edit_and_ranks_all_versions(tmp_path):
    # lineage 0: round 0 SR 0.8, its edit (round 1) SR 0.2: far beyond the noise -> revert;
    # lineage 1: round 0 SR 0.50, round 1 SR 0.48: within the noise -> keep the edit
    table = {("s2-r00-c00"): 0.8, ("s2-r01-c00"): 0.2, ("s2-r00-c01"): 0.5, ("s2-r01-c01"): 0.48}

    def evaluate(cfg, ind, runs, folder):
        sr = table.get(ind.id, 0.3)
        return {"SR": sr, "CR": 1 - sr, "TR": 0.0, "NT": 20.0, "PL": 10.0, "ITR": 5.0, "SD": 0.4}, []

    init = [Individual(id=f"s1-c{k}", generation=0, source=f"# v{k}\n" + SEED_REWARD_SOURCE,
                       func_name="compute_reward", operation="initial") for k in range(2)]
    cfg = RefineConfig(stage="stage2", rounds=3, train_steps=100, eval_episodes=50,
                       keep_rule="revert_z")
    prop = ScriptedRefiner()
    s = RefineSearch(cfg, prop, init, tmp_path, train=FakeTrainer(), evaluate=evaluate)
    final, ranking = s.run()
    r2 = s.rounds[2]
    assert r2[0].parents == ("s2-r00-c00",) and r2[0].extra["base"]["reverted"]
    assert r2[1].parents == ("s2-r01-c01",) and not r2[1].extra["base"]["reverted"]
    # the round-2 refinement of lineage 0 was shown the best version's metrics and its history
    fb0 = [fb for cid, fb in prop.calls if cid == "s2-r00-c00"][-1]
    assert fb0.metrics["SR"] == 0.8 and "s2-r01-c00" in fb0.history and "reverted" in fb0.history
    assert "+- 0.06" in fb0.history, "SR's standard error over 50 episodes (0.8: 0.057)"
    # the ranking covers all 6 measured versions; the best of them is an early one
    assert len(ranking.order) == 6 and final[0].id == "s2-r00-c00"
    hist = s.history_table()
    assert bool(hist.loc[(hist["round"] == 1) & (hist["lineage"] == 0), "reverted"].iloc[0])


def test_failed_training_error_reaches_the_llm_prompt(tmp_path):
    from evonav.llm.backend import BackendConfig, OpenAIBackend
    from evonav.llm.checking import make_checker
    from evonav.llm.fake_server import FakeChatServer
    from evonav.llm.llm_proposer import LLMProposer

    def train(cfg, pop, rd, ck):
        return {i.id: [FakeRun(s, ok=False, model_path=None,
                               failure={"kind": "exception",
                                        "message": "reward returned nan at step 123"})
                       for s in cfg.train_seeds] for i in pop}

    ok_code = "```python\ndef compute_reward(inst, traj):\n    return 0.5\n```"
    with FakeChatServer(responder=lambda req: ok_code) as srv:
        be = OpenAIBackend(BackendConfig(base_url=srv.base_url, model="m", max_retries=0))
        prop = LLMProposer(be, None, {"seed": 0}, checker=make_checker(smoke=False))
        cfg = RefineConfig(stage="stage2", rounds=2, train_steps=100, eval_episodes=2)
        s = RefineSearch(cfg, prop, _initial(1)[:1], tmp_path, train=train, evaluate=fake_evaluate)
        with pytest.raises(RuntimeError, match="no candidate's training succeeded"):
            s.run()
        user = srv.requests[0]["messages"][1]["content"]
    assert "reward returned nan at step 123" in user and "nothing was measured" in user
    assert "SR: 0.0000" not in user and "| failed: exception" in user


def test_metric_table_in_the_prompt_gives_units(tmp_path):
    from evonav.llm.backend import BackendConfig, OpenAIBackend
    from evonav.llm.base import CandidateView, Feedback, OpContext
    from evonav.llm.checking import make_checker
    from evonav.llm.fake_server import FakeChatServer
    from evonav.llm.llm_proposer import LLMProposer

    with FakeChatServer() as srv:
        be = OpenAIBackend(BackendConfig(base_url=srv.base_url, model="m", max_retries=0))
        prop = LLMProposer(be, None, {"seed": 0}, checker=make_checker(smoke=False))
        prop.refine(CandidateView(id="a", source=SEED_REWARD_SOURCE),
                    Feedback(metrics={"SR": 0.6, "ITR": 4.0}, history="| round | ... |"),
                    context=OpContext(stage="stage2", seed=1))
        user = srv.requests[0]["messages"][1]["content"]
    assert "SR: 0.6000 (fraction of episodes" in user and "ITR: 4.0000 (percent of steps" in user
    assert "| round | ... |" in user
