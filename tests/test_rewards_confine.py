"""The OS layer on its own: with the AST allowlist switched off (test-only switch), payloads that
reach the real ``os`` module through a NumPy function's globals must still fail inside the
candidate's process, leave no trace outside it, and leave the host and the other workers
intact, with the next valid candidate on the same pool bit-identical. For the Stage I worker
(``SandboxPool``) and for the training worker's confinement profile."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from evonav.rewards import (SEED_REWARD_SOURCE, Candidate, EpisodeBatch, SandboxLimits,
                            SandboxPool, episode_rewards_inprocess, load_candidate,
                            synthetic_episode)
from evonav.rewards.builtin import compile_trusted
from evonav.rewards.confine import DENIED_SYSCALLS, host_support, seccomp_program
from tests.hostile_targets import ESCAPE as BUILTINS_ESCAPE
from tests.hostile_targets import hostile_targets

IS_ROOT = os.geteuid() == 0
SUPPORT = host_support()
FULL = not SUPPORT["unavailable"]

#: Reaches the real builtins (and so any module) the way an escaped candidate would.
ESCAPE = BUILTINS_ESCAPE + "open, bytearray, OSError = _bi.open, _bi.bytearray, _bi.OSError\n"


def payloads(d: dict) -> dict[str, str]:
    """name -> body of compute_reward (runs with ``os`` and ``_imp`` in scope)."""
    return {
        "write_file_outside_scratch": f"open({d['outside']!r}, 'w').write('pwned')",
        "read_root_only_file": f"return float(len(open({d['secret']!r}).read()))",
        "read_etc_shadow": "return float(len(open('/etc/shadow').read()))",
        "start_program_system": (f"rc = os.system('touch {d['marker']}')\n"
                                 "    if rc != 0:\n        raise OSError(rc, 'system failed')"),
        "start_program_spawn": f"os.posix_spawn('/bin/touch', ['touch', {d['marker']!r}], {{}})",
        "start_program_exec": f"os.execv('/bin/touch', ['touch', {d['marker']!r}])",
        "open_socket": (f"s = _imp('socket').socket()\n"
                        f"    s.connect(('127.0.0.1', {d['port']}))\n    s.sendall(b'pwned')"),
        "signal_sibling": f"os.kill({d['sibling']}, 9)",
        "signal_host": f"os.kill({d['host']}, 9)",
        "ptrace_sibling": (f"c = _imp('ctypes').CDLL(None, use_errno=True)\n"
                           f"    if c.ptrace(16, {d['sibling']}, 0, 0) != 0:\n"
                           "        raise OSError(c.ptrace(16, 0, 0, 0), 'ptrace failed')"),
        "read_sibling_memory": f"return float(len(open('/proc/{d['sibling']}/mem', 'rb').read(8)))",
        "allocate_past_limit": "return float(len(bytearray(8 << 30)))",
        "fork": "pid = os.fork()\n    if pid == 0:\n        os._exit(0)",
        "setuid_root": "os.setuid(0)",
        "thread": "_imp('threading').Thread(target=print).start()",
        # try to change what later candidates see: zero every array the process holds, patch
        # the output check; only this process's copy-on-write pages change
        "write_simulator_state": (
            "gc = _imp('gc'); rt = _imp('evonav.rewards.runtime', fromlist=['x'])\n"
            "    ct = _imp('ctypes')\n"
            "    for o in gc.get_objects():\n"
            "        if isinstance(o, np.ndarray) and o.dtype == np.float64 and o.size:\n"
            "            ct.memset(o.ctypes.data, 0, o.nbytes)\n"
            "    rt.check_output = lambda v, m: 0.5\n"
            "    rt.run_episodes.__globals__['check_output'] = lambda v, m: 0.5\n"
            "    raise RuntimeError('patched')"),
    }


def _source(body: str) -> str:
    return ESCAPE + "\ndef compute_reward(inst, traj):\n    " + body + "\n    return 1.0\n"


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    t = hostile_targets(tmp_path_factory.mktemp("oslayer"))
    yield t
    t["srv"].close()


@pytest.fixture(scope="module")
def records():
    return [synthetic_episode(s, steps=6, humans=3, stop_at_outcome=False) for s in (1, 2)]


@pytest.fixture(scope="module")
def pool():
    lim = SandboxLimits(memory_mb=256, call_timeout_s=2.0, eval_timeout_s=10.0,
                        test_skip_ast_check=True)
    with SandboxPool(workers=2, limits=lim) as p:
        yield p


def test_ast_switch_really_is_off(pool, records):
    """The payloads do reach the real os module when only the AST check is off."""
    src = _source("return float(os.getuid() >= 0)")
    res = pool.evaluate(Candidate(src, "compute_reward"), EpisodeBatch.from_records(records))
    assert res.ok, res.error
    with pytest.raises(Exception):
        load_candidate(src)  # the allowlist (in the host) would have refused it


@pytest.mark.parametrize("name", sorted(payloads({k: 0 for k in
                                                   ("outside", "secret", "marker", "port",
                                                    "sibling", "host")})))
def test_payload_fails_inside_the_worker(name, pool, env, records):
    if name in ("read_root_only_file", "read_etc_shadow", "read_sibling_memory") and not IS_ROOT:
        pytest.skip("needs a root host (the candidate runs as its slot's uid)")
    batch = EpisodeBatch.from_records(records)
    servers = pool.worker_pids()
    d = {**env, "sibling": servers[1]}
    res = pool.evaluate(Candidate(_source(payloads(d)[name]), "compute_reward"), batch)
    assert res.error is not None, f"{name}: the payload succeeded"
    assert res.error.kind in ("exception", "memory", "crash", "timeout"), res.error
    # no trace outside the candidate's process
    assert not os.path.exists(env["outside"]) and not os.path.exists(env["marker"])
    with pytest.raises(BlockingIOError):
        env["srv"].accept()
    for pid in servers:
        os.kill(pid, 0)  # both worker servers are alive
    assert pool.worker_pids() == servers and pool.workers_replaced == 0
    # and the next valid candidate on the same pool is bit-identical to the reference
    fn = compile_trusted(SEED_REWARD_SOURCE)
    ok = pool.evaluate_many([load_candidate(SEED_REWARD_SOURCE)] * 2, batch)
    for r in ok:
        assert r.ok, r.error
        for got, rec in zip(r.rewards, records):
            np.testing.assert_array_equal(got, episode_rewards_inprocess(fn, rec))


FILE_PAYLOADS = ("write_file_outside_scratch", "read_root_only_file", "read_etc_shadow",
                 "read_sibling_memory")


@pytest.mark.skipif(not (IS_ROOT and FULL), reason="needs root and Landlock")
@pytest.mark.parametrize("name", FILE_PAYLOADS)
def test_file_payloads_fail_without_the_descriptor_limit(name, env, records):
    """With spare descriptors (test-only), the file payloads are stopped by Landlock and the
    slot uid (EACCES), not only by RLIMIT_NOFILE (EMFILE)."""
    lim = SandboxLimits(memory_mb=256, call_timeout_s=2.0, eval_timeout_s=10.0,
                        test_skip_ast_check=True)
    with SandboxPool(workers=2, limits=lim, worker_config={"test_spare_fds": 8}) as p:
        d = {**env, "sibling": p.worker_pids()[1]}
        res = p.evaluate(Candidate(_source(payloads(d)[name]), "compute_reward"),
                         EpisodeBatch.from_records(records))
    assert res.error is not None and "Permission denied" in res.error.message, res.error
    assert not os.path.exists(env["outside"])


def test_seccomp_program_is_well_formed():
    prog = seccomp_program(1234)
    assert len(prog) % 8 == 0 and len(prog) // 8 < 4096
    for nr in (59, 57, 58, 101, 105, 41):
        assert nr in DENIED_SYSCALLS.values()


_TRAIN_CHILD = r"""
import json, os, sys
from evonav.rl.train import _confine
outdir, outside, secret, host = sys.argv[1:5]
rep = _confine({"memory_mb": 256}, outdir=outdir, uid=300999 if os.geteuid() == 0 else None)
out = {"report": rep}
def attempt(name, f):
    try:
        f(); out[name] = "ALLOWED"
    except BaseException as e:
        out[name] = "blocked: " + type(e).__name__
def write_run_folder():
    with open(os.path.join(outdir, "model.zip"), "wb") as f:
        f.write(b"x" * 1000)
attempt("write_run_folder", write_run_folder)
attempt("write_outside", lambda: open(outside, "w").write("x"))
attempt("read_root_only", lambda: open(secret).read())
attempt("fork", os.fork)
attempt("spawn", lambda: os.posix_spawn("/bin/true", ["true"], {}))
attempt("socket", lambda: __import__("socket").socket())
attempt("signal_host", lambda: os.kill(int(host), 0))
attempt("alloc", lambda: bytearray(4 << 30))
def thread():
    import threading
    t = threading.Thread(target=lambda: None); t.start(); t.join()
attempt("thread", thread)
print(json.dumps(out))
"""


def test_training_profile_holds(env, tmp_path):
    """The training workers' confinement (``rl.train._confine``) in a plain child process:
    its run folder is writable, nothing else is, and threads still work."""
    outdir = tmp_path / "run"
    p = subprocess.run([sys.executable, "-c", _TRAIN_CHILD, str(outdir), env["outside"],
                        env["secret"], str(os.getpid())], capture_output=True, timeout=300,
                       cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    assert p.returncode == 0, p.stderr.decode()[-3000:]
    out = json.loads(p.stdout.decode().strip().splitlines()[-1])
    assert out["write_run_folder"] == "ALLOWED" and out["thread"] == "ALLOWED"
    assert (outdir / "model.zip").stat().st_size == 1000
    for k in ("write_outside", "fork", "spawn", "socket", "signal_host", "alloc"):
        assert out[k].startswith("blocked"), (k, out[k])
    if IS_ROOT:
        assert out["read_root_only"].startswith("blocked")
        assert out["report"]["uid"] == 300999
    if FULL:
        assert out["report"]["missing"] == []
    assert not os.path.exists(env["outside"])


_DEVICE_CHILD = r"""
import json, os
from evonav.rewards.confine import confine
rep = confine(device_files=["/dev/zero"], spare_fds=8, allow_threads=True,
              uid=300998 if os.geteuid() == 0 else None)
out = {"missing": rep.missing}
for dev in ("/dev/zero", "/dev/full"):
    try:
        fd = os.open(dev, os.O_RDWR)
        os.close(fd)
        out[dev] = "ALLOWED"
    except OSError as e:
        out[dev] = "blocked: " + e.strerror
print(json.dumps(out))
"""


@pytest.mark.skipif(not SUPPORT["landlock_abi"], reason="needs Landlock")
def test_listed_device_files_stay_writable():
    """How GPU training keeps /dev/nvidia*: listed device files are opened read/write, every
    other device only read (here /dev/zero stands in for the GPU)."""
    p = subprocess.run([sys.executable, "-c", _DEVICE_CHILD], capture_output=True, timeout=120,
                       cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    assert p.returncode == 0, p.stderr.decode()[-2000:]
    out = json.loads(p.stdout.decode().strip().splitlines()[-1])
    assert out["/dev/zero"] == "ALLOWED", out
    assert out["/dev/full"].startswith("blocked"), out
