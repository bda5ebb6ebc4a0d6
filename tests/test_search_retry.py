"""The search's trainings (Stage II/III refinement, the fidelity measurements of
proxy_consistency, Eureka and CARD) retrain a checkpointed failure of the machinery -- a crashed
worker or the training's wall-clock limit, which machine load decides -- and keep reusing one
the candidate caused. The retry itself is tested on run_trainings in test_rl_workers.py; here
each caller is checked to ask for it, and a stored wall-clock timeout is shown to train again."""

from __future__ import annotations

from pathlib import Path

import pytest

import evonav.rl.workers as workers
from evonav.rewards.builtin import SEED_REWARD_SOURCE
from evonav.rl.tasks import load_checkpoint, save_checkpoint
from evonav.rl.result import TrainResult
from evonav.search.population import Individual
from evonav.search.refine import RefineConfig, training_tasks


def _capture(monkeypatch) -> list[dict]:
    seen: list[dict] = []

    def fake_run(tasks, **kw):
        seen.append(kw)
        return {t.task_id: TrainResult.failed("crash", "fake", reward=t.task_id) for t in tasks}

    monkeypatch.setattr(workers, "run_trainings", fake_run)
    return seen


def _ind() -> Individual:
    return Individual(id="s1-c0", generation=0, source=SEED_REWARD_SOURCE,
                      func_name="compute_reward", operation="initial")


def test_refinement_and_fidelity_trainings_retry_infrastructure_failures(monkeypatch, tmp_path):
    from evonav.search.refine_rl import default_train

    seen = _capture(monkeypatch)
    cfg = RefineConfig(stage="stage2", rounds=1, train_steps=100, eval_episodes=2)
    out = default_train(cfg, [_ind()], tmp_path / "g00", tmp_path / "ckpt")
    assert list(out) == ["s1-c0"] and seen[0]["retry_failed"] is workers.infrastructure_failure


def test_eureka_card_trainings_retry_infrastructure_failures(monkeypatch, tmp_path):
    from evonav.params import load_preset
    from evonav.search.reward_design import train_all, training_config

    seen = _capture(monkeypatch)
    cfg = training_config(load_preset("smoke"), "eureka", "random")
    out = train_all(cfg, [("e-c0", SEED_REWARD_SOURCE)], tmp_path / "r", tmp_path / "ckpt")
    assert set(out) == {"e-c0"} and seen[0]["retry_failed"] is workers.infrastructure_failure


@pytest.mark.parametrize("failure,retried", [
    ({"kind": "timeout", "message": "training ran past its 1800 s wall-clock limit",
      "limit": "training_wall_clock"}, True),
    ({"kind": "exception", "message": "ZeroDivisionError: division by zero"}, False),
])
def test_a_stored_wall_clock_timeout_trains_again(tmp_path: Path, failure, retried) -> None:
    """The case met on the laptop proxy_consistency run: trainings killed at stage3's 1800 s
    limit while the machine was overloaded were stored as failures and would have been reused."""
    cfg = RefineConfig(stage="stage2", rounds=1, train_steps=100, eval_episodes=2)
    task = training_tasks(cfg, [_ind()], tmp_path / "g00")[0]
    res = TrainResult.failed(failure["kind"], failure["message"], reward="s1-c0")
    res.failure.update(failure)
    save_checkpoint(tmp_path / "ckpt", task, res)
    got = load_checkpoint(tmp_path / "ckpt", task, retry_failed=workers.infrastructure_failure)
    assert (got is None) is retried
