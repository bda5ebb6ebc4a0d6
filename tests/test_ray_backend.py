"""The Ray backend's handling of lost and failed Ray tasks (no cluster: a scripted ``ray``)."""

from __future__ import annotations

import os

import pytest

from evonav.rl import ray_backend
from evonav.rl.tasks import INFRA_KINDS, TrainTask, infrastructure_failure
from evonav.rl.train import TrainResult

rx = pytest.importorskip("ray.exceptions", reason="needs the ray package (environment.lock)")


class ScriptedRay:
    """The part of ``ray`` that :func:`ray_backend.drive` uses: each submission of a task takes
    the next outcome of its script (an exception to raise from ``get``, or a result)."""

    exceptions = rx

    def __init__(self, script: dict[str, list]) -> None:
        self.script = {k: list(v) for k, v in script.items()}
        self.submitted: list[str] = []

    def submit(self, task: TrainTask) -> tuple[str, int]:
        self.submitted.append(task.task_id)
        return (task.task_id, len(self.submitted))

    def wait(self, refs, num_returns=1):
        return sorted(refs, key=lambda r: r[1])[:num_returns], []

    def get(self, ref):
        outcome = self.script[ref[0]].pop(0)
        if isinstance(outcome, BaseException):
            raise outcome
        return outcome


def _task(tid: str, tmp_path) -> TrainTask:
    return TrainTask(task_id=tid, reward="crowdnav", algo="a2c_proxy", policy="proxy_a2c",
                     sim=None, steps=10, seed=0, outdir=str(tmp_path / tid))


def _ok(tid: str) -> dict:
    return TrainResult(ok=True, reward="crowdnav", reward_kind="builtin", algo="a2c_proxy",
                       policy="proxy_a2c", seed=0, env_steps=10, extra={"tid": tid}).to_dict()


def _drive(script, tmp_path, retries=ray_backend.LOST_RETRIES):
    fake = ScriptedRay(script)
    got: dict[str, TrainResult] = {}
    jobs = [(_task(t, tmp_path), _task(t, tmp_path)) for t in script]
    ray_backend.drive(fake, jobs, fake.submit, lambda t, r: got.__setitem__(t.task_id, r),
                      retries=retries)
    return got, fake


def test_a_lost_node_is_retried_and_recorded(tmp_path) -> None:
    died = rx.NodeDiedError("Task failed because the node it was running on is dead")
    got, fake = _drive({"a": [_ok("a")], "b": [died, rx.WorkerCrashedError(), _ok("b")]}, tmp_path)
    assert got["a"].ok and "ray_lost" not in got["a"].extra
    assert got["b"].ok and got["b"].extra["tid"] == "b"
    assert [x["error"] for x in got["b"].extra["ray_lost"]] == ["NodeDiedError",
                                                                 "WorkerCrashedError"]
    assert fake.submitted.count("b") == 3 and fake.submitted.count("a") == 1


def test_lost_past_the_retries_is_a_typed_infrastructure_failure(tmp_path) -> None:
    lost = [rx.NodeDiedError("node gone"), rx.OwnerDiedError("ff" * 28, "", ""),
            rx.NodeDiedError("again")]
    got, fake = _drive({"b": lost}, tmp_path, retries=2)
    f = got["b"].failure
    assert not got["b"].ok and f["kind"] == "crash" and f["kind"] in INFRA_KINDS
    assert f["ray_error"] == "NodeDiedError" and f["attempts"] == 3
    assert "lost 3 times" in f["message"]
    assert infrastructure_failure(f)  # a rerun of the stage trains it again
    assert len(got["b"].extra["ray_lost"]) == 3 and fake.submitted == ["b"] * 3


def test_other_ray_errors_are_not_retried(tmp_path) -> None:
    raised = rx.RayTaskError("ray_entry", "Traceback ...", ImportError("no module evonav"))
    unschedulable = rx.TaskUnschedulableError("no node has the resources")
    got, fake = _drive({"t": [raised], "u": [unschedulable]}, tmp_path)
    assert got["t"].failure["kind"] == "internal" and "ImportError" in got["t"].failure["message"]
    assert got["u"].failure["kind"] == "crash" and got["u"].failure["ray_error"] == \
        "TaskUnschedulableError"
    assert all(infrastructure_failure(r.failure) for r in got.values())
    assert sorted(fake.submitted) == ["t", "u"]


def test_loopback_only_is_scoped(monkeypatch) -> None:
    from ray._private import ray_constants

    monkeypatch.delenv(ray_backend.SINGLE_MACHINE_ENV, raising=False)
    before = ray_constants.ENABLE_RAY_CLUSTER
    with ray_backend.loopback_only():
        assert os.environ[ray_backend.SINGLE_MACHINE_ENV] == "0"
        assert ray_constants.ENABLE_RAY_CLUSTER is False
    assert ray_backend.SINGLE_MACHINE_ENV not in os.environ
    assert ray_constants.ENABLE_RAY_CLUSTER == before
