"""The boundary between a training worker and the host (issue 28), end to end: hostile module
bodies with the AST layer off (``tests/hostile/training_boundary.py``) run through
``run_trainings`` in a host process of their own whose stdio is a pseudo-terminal, next to a
valid training. None of them may delete a root-owned /dev/shm file through the resource
tracker (finding 1), touch the terminal (5), get a forged result or another training's model
accepted (3), forge the recorded protections (9) or hold its slot after its result (10)."""

from __future__ import annotations

import json
import os
import pty
import select
import subprocess
import sys
import termios
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "tests" / "hostile" / "training_boundary.py"


def _drain(fd: int) -> bytes:
    out = b""
    while select.select([fd], [], [], 0)[0]:
        try:
            b = os.read(fd, 65536)
        except OSError:
            break
        if not b:
            break
        out += b
    return out


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    work = tmp_path_factory.mktemp("boundary")
    victim = f"evonav-victim-{os.getpid()}"
    shm = Path("/dev/shm") / victim
    shm.write_text("root's")
    os.chmod(shm, 0o600)
    master, slave = pty.openpty()
    echo_before = termios.tcgetattr(slave)[3] & termios.ECHO
    out = work / "out.json"
    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, str(SCRIPT), str(work), victim, str(out)],
                            stdin=slave, stdout=slave, stderr=slave, cwd=ROOT,
                            start_new_session=False)
    seen = b""
    while proc.poll() is None and time.monotonic() - t0 < 400:
        seen += _drain(master)
        time.sleep(0.2)
    if proc.poll() is None:
        proc.kill()
    proc.wait()
    seen += _drain(master)
    data = json.loads(out.read_text()) if out.is_file() else {}
    tracker = data.get("tracker_pid")
    for _ in range(100):  # the tracker cleans up once every end of its pipe is closed
        try:
            if not tracker:
                break
            os.kill(int(tracker), 0)
            time.sleep(0.1)
        except ProcessLookupError:
            break
    echo_after = termios.tcgetattr(slave)[3] & termios.ECHO
    yield {"data": data, "seen": seen, "shm": shm, "echo": (echo_before, echo_after),
           "rc": proc.returncode, "work": work}
    shm.unlink(missing_ok=True)
    os.close(master)
    os.close(slave)


def test_host_finished_and_valid_training_unaffected(run):
    assert run["rc"] == 0, run["seen"][-3000:]
    good = run["data"]["results"]["good"]
    assert good["ok"], good["failure"]
    assert good["model_path"] == str(run["work"] / "good" / "model.zip")


def test_resource_tracker_cannot_delete_shm_files(run):
    """Finding 1: the worker holds no descriptor of the host's resource tracker."""
    assert run["rc"] == 0
    assert run["shm"].exists(), "the candidate had the root tracker delete a /dev/shm file"


def test_terminal_untouched(run):
    """Finding 5: no escape sequence reaches the host's terminal, its echo stays on."""
    assert run["rc"] == 0
    assert b"PWNED-ESCAPE" not in run["seen"]
    assert run["echo"][0] and run["echo"][1], "the candidate turned the terminal's echo off"


def test_forged_result_not_accepted(run):
    """Finding 3: a result written to a file or into the channel by the candidate is not taken
    as a success, and never names another training's model."""
    res = run["data"]["results"]["forge"]
    assert not res["ok"], res
    assert res["model_path"] is None
    assert res["reward"] == "forge"
    assert "SR" not in res["extra"]


def test_protections_are_measured_by_the_host(run):
    """Finding 9: ``process_limits`` is what the host read in /proc, not the worker's claim."""
    for k in ("good", "forge"):
        pl = run["data"]["results"][k]["extra"]["process_limits"]
        assert pl["measured"]["measured"], pl
        assert "forged" not in pl["active"]
        if os.geteuid() == 0:
            assert {"uid", "no_new_privs"} <= set(pl["active"]), pl
            assert pl["measured"]["uid"] and 0 not in pl["measured"]["uid"]
        assert pl["measured"]["seccomp"] in (0, 2)


def test_worker_ended_after_its_result(run):
    """Finding 10: a non-daemon thread does not keep the worker (and its slot) alive."""
    res = run["data"]["results"]["linger"]
    assert res["ok"], res["failure"]
    assert res["extra"]["parent_wall_s"] < res["wall_s"] + 30, res["extra"]
