"""The host reads what a training worker left as untrusted data (issue 28, findings 2-4): no
symlink followed out of a run folder (published files, Stage III's best models, the model the
evaluation loads), no FIFO opened blockingly (the progress line), no model path a worker chose."""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import pytest

from evonav.untrusted import UntrustedFileError, copy_under, read_under

IS_ROOT = os.geteuid() == 0


@pytest.fixture()
def secret(tmp_path):
    p = tmp_path / "root_only_secret"
    p.write_text("root's secret")
    os.chmod(p, 0o600)
    return p


def _run_folder(tmp_path: Path, secret: Path) -> Path:
    """A run folder whose worker replaced train/model.zip and train/curve.csv by links."""
    folder = tmp_path / "run"
    (folder / "train").mkdir(parents=True)
    (folder / "eval").mkdir()
    (folder / "eval" / "eval.json").write_text("{}")
    os.symlink(secret, folder / "train" / "model.zip")
    os.symlink(secret, folder / "train" / "curve.csv")
    (folder / "train" / "train_result.json").write_text('{"ok": false}')
    return folder


def test_publish_never_copies_a_link(tmp_path, secret):
    """Finding 2: ``protocol._publish`` leaves out a symlinked model instead of copying its
    target into the published results."""
    from evonav.rl.protocol import _publish

    run = SimpleNamespace(folder=_run_folder(tmp_path, secret), seed=0, setting="random",
                          method=SimpleNamespace(key="m"))
    dst = _publish(run, tmp_path / "out")
    for f in dst.iterdir():
        assert "root's secret" not in f.read_text(errors="replace"), f
    assert not (dst / "model.zip").exists()
    assert (dst / "train_result.json").read_text() == '{"ok": false}'
    assert "model.zip" in (dst / "refused.txt").read_text()


def test_stage3_copies_only_the_runs_own_regular_model(tmp_path, secret):
    """Finding 2: Stage III's ``best/`` gets no file a worker-supplied ``model_path`` or a
    link points at."""
    from evonav.stages.stage3 import _copy_model

    out = tmp_path / "best"
    out.mkdir()
    run = tmp_path / "train"
    run.mkdir()
    os.symlink(secret, run / "model.zip")
    assert not _copy_model({"outdir": str(run), "model_path": str(run / "model.zip"),
                            "seed": 0}, out)
    assert not _copy_model({"outdir": str(run), "model_path": str(secret), "seed": 1}, out)
    assert list(out.iterdir()) == []
    (run / "model.zip").unlink()
    (run / "model.zip").write_bytes(b"PK model")
    assert _copy_model({"outdir": str(run), "model_path": str(run / "model.zip"), "seed": 2},
                       out)
    assert (out / "model_seed2.zip").read_bytes() == b"PK model"


def test_safe_load_refuses_a_symlinked_model(tmp_path, secret):
    """Finding 3: the evaluation never loads the file a model link points at."""
    from evonav.rl.safe_load import UnsafeModelError, _read_archive

    os.symlink(secret, tmp_path / "model.zip")
    with pytest.raises(UnsafeModelError, match="refused"):
        _read_archive(tmp_path / "model.zip")


def test_result_names_only_the_tasks_own_model(tmp_path, secret):
    """Finding 3: whatever ``model_path`` a worker's result names, the host takes its task's
    ``<outdir>/model.zip``, and a link there makes the success a crash."""
    from evonav.rl.channel import FrameReader
    from evonav.rl.isolated import Running, rederive
    from evonav.rl.train import TrainResult
    from evonav.rl.workers import TrainTask

    outdir = tmp_path / "mine"
    outdir.mkdir()
    other = tmp_path / "other.zip"
    other.write_bytes(b"PK other")
    task = TrainTask(task_id="t", reward={"kind": "candidate", "name": "t",
                                          "source": "def compute_reward(inst, traj):\n"
                                                    "    return 0.0\n"},
                     algo={"preset": "a2c_proxy", "num_envs": 2}, policy="proxy_a2c", sim=None,
                     steps=100, seed=3, outdir=str(outdir))
    r_fd, w_fd = os.pipe()
    os.close(w_fd)
    r = Running(task, None, tmp_path / "result.json", time.perf_counter(),
                reader=FrameReader(r_fd))
    forged = dict(ok=True, reward="good", reward_kind="builtin", algo="x", policy="y", seed=9,
                  model_path=str(other), wall_s=1e9, env_steps=100)
    res = rederive(TrainResult(**forged), r)
    assert not res.ok and res.model_path is None and res.failure["kind"] == "crash"
    (outdir / "model.zip").write_bytes(b"PK mine")
    res = rederive(TrainResult(**forged), r)
    assert res.ok and res.model_path == str(outdir / "model.zip")
    assert (res.reward, res.reward_kind, res.seed) == ("t", "candidate", 3)
    assert res.wall_s < 1e6
    (outdir / "model.zip").unlink()
    os.symlink(other, outdir / "model.zip")
    assert not rederive(TrainResult(**forged), r).ok
    r.reader.close()


def test_progress_read_does_not_block_on_a_fifo(tmp_path):
    """Finding 4: a FIFO at ``sb3/progress.csv`` cannot hang the host's progress line."""
    from evonav.progress import _sb3_timesteps

    (tmp_path / "sb3").mkdir()
    os.mkfifo(tmp_path / "sb3" / "progress.csv")
    out: list[int] = []
    t = threading.Thread(target=lambda: out.append(_sb3_timesteps(
        tmp_path / "sb3" / "progress.csv")), daemon=True)
    t.start()
    t.join(10)
    if t.is_alive():  # unblock the thread so the test process can exit
        fd = os.open(tmp_path / "sb3" / "progress.csv", os.O_WRONLY | os.O_NONBLOCK)
        os.close(fd)
    assert out == [0], "the host blocked opening a FIFO"


def test_progress_read_ignores_links(tmp_path, secret):
    from evonav.progress import _sb3_timesteps

    csv = tmp_path / "real.csv"
    csv.write_text("a,time/total_timesteps\n1,7\n")
    (tmp_path / "sb3").mkdir()
    os.symlink(csv, tmp_path / "sb3" / "progress.csv")
    assert _sb3_timesteps(tmp_path / "sb3" / "progress.csv") == 0
    os.unlink(tmp_path / "sb3" / "progress.csv")
    os.replace(csv, tmp_path / "sb3" / "progress.csv")
    assert _sb3_timesteps(tmp_path / "sb3" / "progress.csv") == 7


def test_untrusted_reader_refusals(tmp_path, secret):
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "f").write_bytes(b"x" * 100)
    os.symlink(tmp_path / "d", tmp_path / "ld")
    os.mkfifo(tmp_path / "d" / "fifo")
    assert read_under(tmp_path, "d/f", 100) == b"x" * 100
    for rel, cap in (("ld/f", 100), ("d/f", 99), ("d/fifo", 100), ("d", 100), ("../d/f", 100),
                     ("/etc/passwd", 100), ("d/missing", 100)):
        with pytest.raises(UntrustedFileError):
            read_under(tmp_path, rel, cap)
    os.symlink(secret, tmp_path / "dst")  # an existing link at the destination is replaced
    copy_under(tmp_path, "d/f", tmp_path / "dst", 100)
    assert not (tmp_path / "dst").is_symlink() and secret.read_text() == "root's secret"
