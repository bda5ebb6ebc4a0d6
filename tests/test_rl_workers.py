"""Parallel training executor: per-task results, failures, crash isolation, checkpoints, Ray."""

from __future__ import annotations

import json
import time

import pytest

from evonav.rl.workers import (TrainTask, infrastructure_failure, load_checkpoint, ray_available,
                               run_trainings, save_checkpoint)
from tests.rl_fakes import fake_env_factory

ALGO = {"preset": "a2c_proxy", "num_envs": 2}


def _task(tid: str, reward: str, tmp_path, steps: int = 200) -> TrainTask:
    return TrainTask(task_id=tid, reward=reward, algo=ALGO, policy="proxy_a2c", sim=None,
                     steps=steps, seed=0, outdir=str(tmp_path / tid),
                     options={"log_formats": [], "save_model": True})


def test_pool_returns_per_task_results_and_resumes(tmp_path) -> None:
    tasks = [_task("ok_a", "crowdnav", tmp_path), _task("fails", "fail", tmp_path, steps=2000),
             _task("crash", "crash", tmp_path), _task("hang", "hang", tmp_path)]
    seen = []
    t0 = time.perf_counter()
    out = run_trainings(tasks, max_workers=2, checkpoint_dir=tmp_path / "ckpt",
                        env_factory=fake_env_factory, timeout_s=12,
                        on_result=lambda t, r: seen.append(t.task_id))
    assert list(out) == ["ok_a", "fails", "crash", "hang"]
    assert sorted(seen) == sorted(out)
    ok = out["ok_a"]
    assert ok.ok and ok.env_steps >= 200 and ok.model_path and ok.extra["worker_pid"] > 0
    assert out["fails"].failure["kind"] == "non_finite"
    assert out["crash"].failure["kind"] == "crash" and "SIGKILL" in out["crash"].failure["message"]
    assert out["hang"].failure["kind"] == "timeout"
    for t in tasks:  # every finished task has its checkpoint
        assert load_checkpoint(tmp_path / "ckpt", t) is not None
    first = time.perf_counter() - t0

    # a killed stage restarted: everything is skipped, results identical
    t1 = time.perf_counter()
    again = run_trainings(tasks, max_workers=2, checkpoint_dir=tmp_path / "ckpt",
                          env_factory=fake_env_factory, timeout_s=20)
    assert all(r.extra.get("from_checkpoint") for r in again.values())
    assert again["ok_a"].env_steps == ok.env_steps
    assert time.perf_counter() - t1 < first / 4

    # with the protocol's rule, the stored crash and wall-clock timeout are retried, the rest kept
    retry = {t.task_id: load_checkpoint(tmp_path / "ckpt", t, retry_failed=infrastructure_failure)
             is None for t in tasks}
    assert retry == {"ok_a": False, "fails": False, "crash": True, "hang": True}, retry

    # a changed task does not reuse the old checkpoint
    changed = _task("ok_a", "crowdnav", tmp_path, steps=100)
    assert load_checkpoint(tmp_path / "ckpt", changed) is None


def test_corrupt_checkpoint_is_ignored(tmp_path) -> None:
    t = _task("x", "crowdnav", tmp_path)
    (tmp_path / "ckpt").mkdir()
    (tmp_path / "ckpt" / "x.json").write_text("{not json")
    assert load_checkpoint(tmp_path / "ckpt", t) is None
    (tmp_path / "ckpt" / "x.json").write_text(json.dumps({"fingerprint": t.fingerprint()}))
    assert load_checkpoint(tmp_path / "ckpt", t) is None


def test_bad_tasks_are_rejected(tmp_path) -> None:
    with pytest.raises(ValueError, match="file-name safe"):
        _task("../evil", "crowdnav", tmp_path)
    with pytest.raises(ValueError, match="unknown keys"):
        TrainTask("a", "crowdnav", "a2c_proxy", "proxy_a2c", None, 10, 0, str(tmp_path),
                  options={"torch_threads": 4})
    t = _task("a", "crowdnav", tmp_path)
    with pytest.raises(ValueError, match="duplicate"):
        run_trainings([t, t])
    with pytest.raises(ValueError, match="start_method"):
        run_trainings([t], start_method="fork")


@pytest.mark.ray
@pytest.mark.slow  # the default run covers the Ray backend in tests/test_ray_cluster.py
@pytest.mark.skipif(not ray_available(), reason="needs the optional ray package")
def test_ray_backend(tmp_path) -> None:
    tasks = [_task("r1", "crowdnav", tmp_path), _task("r2", "fail", tmp_path, steps=2000)]
    out = run_trainings(tasks, backend="ray", checkpoint_dir=tmp_path / "ckpt",
                        env_factory=fake_env_factory, ray_num_cpus=1, ray_num_gpus=0)
    assert out["r1"].ok and out["r2"].failure["kind"] == "non_finite"


GOOD = '''
import numpy as np
def compute_reward(inst, traj):
    return -float(np.linalg.norm(traj[-1] - inst["robot_goal"])) * 0.01
'''
HOG = '''
import numpy as np
def compute_reward(inst, traj):
    return float(np.ones(400_000_000).sum())
'''


STUCK = '''
import numpy as np
def compute_reward(inst, traj):
    return float(np.broadcast_to(np.ones(1), (1000000, 1000000)).sum())
'''


def test_limits_hold_in_real_env_workers(tmp_path) -> None:
    """Real simulator + sandboxed candidates in confined workers: the good one trains, the
    memory hog fails with its typed failure, and the process limits were applied."""
    def task(tid, src):
        return TrainTask(task_id=tid, reward={"kind": "candidate", "name": tid, "source": src},
                         algo=ALGO, policy="proxy_a2c", sim={"human_num": 5}, steps=200, seed=0,
                         outdir=str(tmp_path / tid), options={"log_formats": ["csv"]})
    stuck = task("stuck", STUCK)
    stuck = TrainTask(**{**stuck.__dict__, "reward": {**stuck.reward,
                                                      "limits": {"call_timeout_s": 0.5}}})
    out = run_trainings([task("good", GOOD), task("hog", HOG), stuck], max_workers=2,
                        limits={"memory_mb": 1024}, timeout_s=120)
    assert out["stuck"].failure["kind"] == "timeout", out["stuck"].failure
    assert "C routine" in out["stuck"].failure["message"]
    assert out["good"].ok, out["good"].failure
    assert "process_limits" in out["good"].extra
    assert (tmp_path / "good" / "model.zip").is_file()
    assert not out["hog"].ok and out["hog"].failure["kind"] == "memory", out["hog"].failure


def test_checkpointed_failures_rerun_when_retry_failed_says_so(tmp_path) -> None:
    """run_trainings(retry_failed=...) trains a stored infrastructure failure again (here a stored
    "internal" one, overwritten by the new success) and reuses a stored candidate failure."""
    from evonav.rl.train import TrainResult

    infra, cand = _task("infra", "crowdnav", tmp_path), _task("cand", "crowdnav", tmp_path)
    save_checkpoint(tmp_path / "ckpt", infra, TrainResult.failed("internal", "PermissionError"))
    save_checkpoint(tmp_path / "ckpt", cand, TrainResult.failed("exception", "ZeroDivisionError"))
    assert load_checkpoint(tmp_path / "ckpt", infra) is not None  # default: reused as before
    out = run_trainings([infra, cand], max_workers=1, checkpoint_dir=tmp_path / "ckpt",
                        env_factory=fake_env_factory, timeout_s=60,
                        retry_failed=infrastructure_failure)
    assert out["infra"].ok and not out["infra"].extra.get("from_checkpoint")
    assert out["cand"].extra.get("from_checkpoint") and out["cand"].failure["kind"] == "exception"
    assert load_checkpoint(tmp_path / "ckpt", infra).ok
