"""The Ray backend on a real two-node cluster on loopback, and on its own local instance.

Two ``ray start`` nodes (tests/ray_cluster.py: separate processes and sessions, own temp dirs and
ports, every node bound to 127.0.0.1, one CPU each) train one Stage III round of two candidates
through ``run_trainings(backend="ray", ray_address=...)`` (the pipeline's own
``default_train``, run by tests/ray_driver.py). With one CPU per node the two trainings run one
on each node; node B is killed (its whole session, SIGKILL) while its training runs. The lost
training is submitted again and trains to the end on the head; both results are the same as
the local backend's for the same tasks (outcome, env-steps, learning curve less its wall-clock
column, model weights bit for bit: the same machine, CPU and packages), and no process of the
cluster, the driver or the trainings is left once the head is stopped.
"""

from __future__ import annotations

import io
import json
import math
import os
import tempfile
import threading
import time
import zipfile
from pathlib import Path

import psutil
import pytest

from evonav.params import deep_update, load_params, repo_root
from evonav.rewards.builtin import SEED_REWARD_SOURCE
from evonav.rl.ray_backend import LOST_ERRORS, ray_available
from evonav.rl.train import TrainResult
from evonav.rl.workers import TrainTask, run_trainings
from tests.ray_cluster import LoopbackCluster, alive
from tests.ray_driver import train_round

pytestmark = [pytest.mark.ray,
              pytest.mark.skipif(not ray_available(), reason="needs the ray package "
                                 "(environment.lock; elsewhere pip install 'evonav[ray]')")]

#: Stage III of params.yaml, cut to a round of seconds per training (ppo_laptop: 1024 env-steps
#: per update, so two updates).
STAGE3 = {"train_steps": 2048, "human_num": 2, "human_nums": [2], "train_seeds": [0],
          "workers": 2, "timeout_s": 300}

LOOPBACK = {"127.0.0.1", "::ffff:127.0.0.1", "::1"}


def _population() -> list[dict]:
    return [{"id": f"s3-c{k}", "generation": 0, "func_name": "compute_reward",
             "operation": "initial", "source": SEED_REWARD_SOURCE.replace("10.0", f"1{k}.0")}
            for k in range(2)]


def _ray_root() -> Path:
    """A short folder for the nodes' temp dirs (Ray's unix sockets live there: paths of at
    most 107 bytes)."""
    base = tempfile.gettempdir()
    return Path(tempfile.mkdtemp(prefix="evr-", dir=base if len(base) <= 40 else "/tmp"))


@pytest.fixture
def cluster():
    root = _ray_root()
    c = LoopbackCluster(root)
    try:
        yield c
    finally:
        c.close()  # kills what is left, also when the test failed
        import shutil

        shutil.rmtree(root, ignore_errors=True)


def _same_floats(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or a == b


def _weights(model_path: str) -> dict:
    import torch

    with zipfile.ZipFile(model_path) as z:
        return torch.load(io.BytesIO(z.read("policy.pth")), map_location="cpu", weights_only=True)


def assert_same_training(got: TrainResult, want: TrainResult) -> None:
    """Same outcome, env-steps, curve (less wall-clock) and model weights."""
    import torch

    assert got.ok and want.ok, (got.failure, want.failure)
    assert (got.reward, got.seed, got.env_steps) == (want.reward, want.seed, want.env_steps)
    assert len(got.curve) == len(want.curve) > 0
    for r, w in zip(got.curve, want.curve):
        assert set(r) == set(w)
        assert all(_same_floats(r[k], w[k]) for k in r if k != "wall_s"), (r, w)
    a, b = _weights(got.model_path), _weights(want.model_path)
    assert list(a) == list(b) and all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.timeout(900)  # node starts are retried on a loaded machine
def test_two_node_cluster_survives_a_killed_node(cluster, tmp_path) -> None:
    t0 = time.monotonic()
    head = cluster.start_node("a")
    node_b = cluster.start_node("b")
    phases = {"nodes up": time.monotonic() - t0}
    params = deep_update(load_params(repo_root() / "params.yaml"),
                         {"stage3": {**STAGE3, "backend": "ray", "ray_address": cluster.address}})
    spec = {"params": params, "population": _population(), "round_dir": str(tmp_path / "ray"),
            "checkpoint_dir": str(tmp_path / "ray-ckpt"), "out": str(tmp_path / "ray.json")}
    (tmp_path / "spec.json").write_text(json.dumps(spec))
    log = tmp_path / "driver.log"
    driver = cluster.run_driver([str(Path(__file__).with_name("ray_driver.py")),
                                 str(tmp_path / "spec.json")], log)
    while not cluster.training_on(node_b):  # node B's training is under way: kill the node
        assert driver.poll() is None, f"the driver ended first:\n{log.read_text()[-3000:]}"
        assert time.monotonic() - t0 < 400, f"no training on node B:\n{log.read_text()[-3000:]}"
        time.sleep(0.2)
    cluster.kill(node_b)
    phases["node B killed"] = time.monotonic() - t0
    # the same round on the local backend, beside the rest of the Ray round (saves its time)
    local_params = deep_update(params, {"stage3": {"backend": "process", "ray_address": None}})
    local: dict[str, object] = {}

    def train_locally() -> None:
        try:
            local.update(train_round(local_params, _population(), tmp_path / "local",
                                     tmp_path / "local-ckpt"))
        except BaseException as e:  # noqa: BLE001 - reported by the test below
            local["error"] = e

    baseline = threading.Thread(target=train_locally)
    baseline.start()
    assert driver.wait(400) == 0, log.read_text()[-3000:]
    phases["round trained"] = time.monotonic() - t0
    left = cluster.stop()
    phases["cluster stopped"] = time.monotonic() - t0
    assert not left, ("still running after the head stopped:",
                      [(p.pid, cluster.tracker.what.get(p.pid)) for p in left])

    got = json.loads(Path(spec["out"]).read_text())
    ray = {k: TrainResult.from_dict(d) for k, d in got.items()}
    lost = {k: r.extra["ray_lost"] for k, r in ray.items() if r.extra.get("ray_lost")}
    assert len(lost) == 1, {k: (r.ok, r.failure, r.extra.get("ray_lost")) for k, r in ray.items()}
    (attempts,) = lost.values()
    assert len(attempts) == 1, attempts
    assert attempts[0]["error"] in LOST_ERRORS + ("OwnerDiedError",), attempts
    if attempts[0]["error"] == "NodeDiedError":
        assert node_b.node_id in attempts[0]["message"]
    assert {r.extra["ray_node_id"] for r in ray.values()} == {head.node_id}  # retried on the head

    baseline.join(600)
    phases["local backend"] = time.monotonic() - t0
    assert "error" not in local, local.get("error")
    assert sorted(local) == sorted(ray)
    print("two-node cluster test, s:", {k: round(v, 1) for k, v in phases.items()})
    for k in ray:
        assert_same_training(ray[k], local[k])


def test_own_instance_is_loopback_only_and_leaves_nothing(tmp_path, monkeypatch) -> None:
    """run_trainings(backend="ray") with no address starts its own instance, bound to
    127.0.0.1 only, and stops it after. (The trainings are not run: ``drive`` is replaced by
    a look at the running instance; the cluster test above trains through the backend.)"""
    import ray

    from evonav.rl import ray_backend
    from evonav.rl.tasks import result_meta

    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    me = psutil.Process()
    before = {p.pid for p in me.children(recursive=True)}
    seen: dict[str, object] = {}

    def look(ray_mod, jobs, submit, finish, *, retries) -> None:
        seen["nodes"] = {n["NodeManagerAddress"] for n in ray_mod.nodes()}
        seen["listening"] = set()
        for p in me.children(recursive=True):  # the instance's processes
            try:
                seen["listening"] |= {c.laddr.ip for c in p.net_connections("inet")
                                      if c.status == psutil.CONN_LISTEN}
            except psutil.Error:
                continue
        for task, _ in jobs:
            finish(task, TrainResult.failed("internal", "not trained", **result_meta(task)))

    monkeypatch.setattr(ray_backend, "drive", look)
    task = TrainTask(task_id="t", reward="crowdnav", algo="a2c_proxy", policy="proxy_a2c",
                     sim=None, steps=10, seed=0, outdir=str(tmp_path / "t"))
    out = run_trainings([task], backend="ray", ray_num_cpus=1, ray_num_gpus=0)
    assert out["t"].failure["message"] == "not trained"
    assert seen["nodes"] == {"127.0.0.1"}
    assert seen["listening"] and seen["listening"] <= LOOPBACK, seen["listening"]
    assert not ray.is_initialized()
    assert os.environ.get(ray_backend.SINGLE_MACHINE_ENV) is None
    deadline = time.monotonic() + 30
    while True:
        new = [p for p in me.children(recursive=True) if p.pid not in before and alive(p)]
        if not new or time.monotonic() > deadline:
            break
        time.sleep(0.5)
    assert not new, [(p.pid, p.name()) for p in new]
