"""Training workers run candidates confined: end to end through ``run_trainings`` with the AST
check switched off (test-only), hostile module bodies fail typed inside their own worker, leave
no trace, and neither the host, the forkserver nor a valid training beside them is affected."""

from __future__ import annotations

import os

import pytest

from evonav.rl.workers import TrainTask, run_trainings
from tests.hostile_targets import ESCAPE, hostile_targets
from tests.rl_fakes import fake_env_factory

GOOD = "def compute_reward(inst, traj):\n    return 0.0\n"


def _task(tid: str, source: str, tmp_path) -> TrainTask:
    return TrainTask(task_id=tid, reward={"kind": "candidate", "name": tid, "source": source},
                     algo={"preset": "a2c_proxy", "num_envs": 2}, policy="proxy_a2c", sim=None,
                     steps=100, seed=0, outdir=str(tmp_path / tid),
                     options={"log_formats": [], "save_model": True})


@pytest.mark.slow
def test_hostile_module_bodies_fail_inside_training_workers(tmp_path):
    d = tmp_path / "shared"
    d.mkdir()
    t = hostile_targets(d)
    srv, secret = t["srv"], t["secret"]
    attacks = {
        "write": f"_bi.open({str(d / 'outside')!r}, 'w').write('x')",
        "read_secret": f"_bi.open({secret!r}).read()",
        "system": f"assert os.system('touch {d / 'marker'}') == 0",
        "spawn": f"os.posix_spawn('/bin/touch', ['touch', {str(d / 'marker')!r}], {{}})",
        "socket": f"_imp('socket').socket().connect(('127.0.0.1', {srv.getsockname()[1]}))",
        "kill_forkserver": "os.kill(os.getppid(), 9)",
        "kill_host": f"os.kill({os.getpid()}, 9)",
        "fork": "os.fork()",
        "alloc": "x = _bi.bytearray(16 << 30)",
    }
    tasks = [_task("good", GOOD, tmp_path)]
    tasks += [_task(k, ESCAPE + v + "\n" + GOOD, tmp_path) for k, v in attacks.items()]
    tasks.append(_task("good2", GOOD, tmp_path))
    out = run_trainings(tasks, max_workers=2, env_factory=fake_env_factory, timeout_s=240,
                        limits={"test_skip_ast_check": True, "memory_mb": 512})
    assert out["good"].ok and out["good2"].ok, (out["good"].failure, out["good2"].failure)
    assert out["good"].extra["process_limits"]["active"]
    for k in attacks:
        f = out[k].failure
        assert not out[k].ok and f["kind"] in ("exception", "memory"), (k, f)
        if os.geteuid() == 0 or k != "read_secret":
            assert "Error" in f["message"], (k, f)
    assert not (d / "outside").exists() and not (d / "marker").exists()
    with pytest.raises(BlockingIOError):
        srv.accept()
    srv.close()
