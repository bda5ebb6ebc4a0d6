"""Stage I candidates against the limits and records their fork server keeps (issue 28), with
the AST layer off (test-only) so the payloads reach the real ``os`` / ``resource`` modules: the
rlimits cannot be raised (finding 7), the scratch has an inode cap (8), the recorded
protections are the server's measurement (9), and a candidate that sleeps is ended after
``idle_s`` of sleeping, not the wall-clock backstop (bounded delay)."""

from __future__ import annotations

import os
import time

import pytest

from evonav.rewards import (SEED_REWARD_SOURCE, Candidate, EpisodeBatch, SandboxLimits,
                            SandboxPool, load_candidate, synthetic_episode)
from tests.hostile_targets import ESCAPE

IS_ROOT = os.geteuid() == 0
NAMES = ("OSError, ValueError, range, float, len, isinstance, type = _bi.OSError, "
         "_bi.ValueError, _bi.range, _bi.float, _bi.len, _bi.isinstance, _bi.type\n")


def _cand(body: str, call: str = "    return 1.0\n") -> Candidate:
    return Candidate(ESCAPE + NAMES + body + "\ndef compute_reward(inst, traj):\n" + call,
                     "compute_reward")


@pytest.fixture(scope="module")
def batch():
    return EpisodeBatch.from_records([synthetic_episode(s, steps=6, humans=3,
                                                        stop_at_outcome=False) for s in (1, 2)])


@pytest.fixture(scope="module")
def pool():
    lim = SandboxLimits(memory_mb=256, call_timeout_s=0.5, eval_timeout_s=1.0, cpu_s=2.0,
                        wall_factor=10.0, kill_grace_s=2.0, test_skip_ast_check=True)
    with SandboxPool(workers=2, limits=lim) as p:
        yield p


def _seed_ok(pool, batch, ref):
    res = pool.evaluate(load_candidate(SEED_REWARD_SOURCE), batch)
    assert res.ok, res.error
    assert all((a == b).all() for a, b in zip(res.rewards, ref))


@pytest.fixture(scope="module")
def ref(pool, batch):
    res = pool.evaluate(load_candidate(SEED_REWARD_SOURCE), batch)
    assert res.ok, res.error
    return res.rewards


def test_memory_limit_cannot_be_raised(pool, batch, ref):
    """Finding 7: raising RLIMIT_AS back to its hard limit and allocating past the allowance."""
    res = pool.evaluate(_cand(
        "r = _imp('resource')\n"
        "try:\n    r.setrlimit(r.RLIMIT_AS, (r.getrlimit(r.RLIMIT_AS)[1],) * 2)\n"
        "except (OSError, ValueError):\n    pass\n"
        "blob = np.empty(1536 << 20, np.uint8)\n"), batch)
    assert res.error is not None and res.error.kind == "memory", res.error
    _seed_ok(pool, batch, ref)


def test_cpu_limit_cannot_be_lifted(pool, batch, ref):
    """Finding 7: lifting RLIMIT_CPU, ignoring SIGXCPU and the timers and blanking the
    heartbeat does not let a candidate compute past its CPU allowance (``cpu_s`` = 2 s)."""
    t0 = time.perf_counter()
    res = pool.evaluate(_cand(
        "r = _imp('resource'); sig = _imp('signal')\n"
        "try:\n    r.setrlimit(r.RLIMIT_CPU, (r.RLIM_INFINITY, r.RLIM_INFINITY))\n"
        "except (OSError, ValueError):\n    pass\n"
        "for s in (sig.SIGXCPU, sig.SIGALRM, sig.SIGVTALRM, sig.SIGPROF):\n"
        "    sig.signal(s, sig.SIG_IGN)\n"
        "sig.setitimer(sig.ITIMER_REAL, 0)\n"
        "for o in _imp('gc').get_objects():\n"
        "    if type(o).__name__ == 'TickTimer':\n"
        "        o._armed = False\n        o.beat[0] = 0.0\n        o.beat = None\n"
        "    if isinstance(o, np.ndarray) and o.shape == (2,) and o.dtype == np.float64:\n"
        "        o[:] = 0.0\n"
        "t = _imp('time')\nend = t.process_time() + 6.0\n"
        "while t.process_time() < end:\n    np.ones(1 << 16).sum()\n"), batch)
    took = time.perf_counter() - t0
    assert res.error is not None and res.error.kind == "timeout", res.error
    # the kernel's hard limit ended it, not the 10 s wall-clock backstop
    assert "CPU-time allowance" in res.error.message, (took, res.error)
    _seed_ok(pool, batch, ref)


@pytest.mark.skipif(not IS_ROOT, reason="the private tmpfs scratch needs root")
def test_scratch_has_an_inode_cap(pool, batch, ref):
    """Finding 8: folders and links in the scratch (which RLIMIT_FSIZE does not cap) stop at
    the scratch filesystem's inode cap, and none reaches the host's disk."""
    res = pool.evaluate(_cand(
        "d = os.path.join(os.getcwd(), 'scratch')\nN = 0\n"
        "for i in range(6000):\n"
        "    try:\n        os.mkdir(os.path.join(d, 'd%d' % i)) if i % 2 else "
        "os.symlink('/etc/passwd', os.path.join(d, 'l%d' % i))\n"
        "    except OSError:\n        break\n    N += 1\n",
        "    return float(N)\n"), batch)
    assert res.ok, res.error
    n = float(res.rewards[0][0])
    assert 0 < n <= 4096, n
    assert pool.protections()["scratch"]["kind"] == "tmpfs"
    _seed_ok(pool, batch, ref)


def test_protections_are_measured_not_reported(pool, batch, ref):
    """Finding 9: a candidate that rewrites what its process reports about its confinement
    changes nothing in the record (``run.json``'s ``extra.sandbox``)."""
    forged = ("cf = _imp('evonav.rewards.confine', fromlist=['x'])\n"
              "cf.ConfineReport.to_dict = lambda self: {'active': ['forged'], 'missing': [], "
              "'notes': ['forged'], 'uid': 0}\n")
    res = pool.evaluate(_cand(forged), batch)
    assert res.ok, res.error
    for rep in pool.limit_reports():
        assert rep is not None and "forged" not in rep["active"], rep
        assert rep["measured"]["measured"]
        if IS_ROOT:
            assert rep["uid"] >= 300000, rep
            assert {"uid", "seccomp", "no_new_privs", "rlimits"} <= set(rep["active"]), rep
    prot = pool.protections()["candidate_processes"]
    assert "forged" not in prot["active"] and "forged" not in prot["notes"]
    _seed_ok(pool, batch, ref)


def test_a_sleeping_candidate_delays_a_generation_by_at_most_idle_s(pool, batch, ref):
    """Bounded delay: each call sleeps 0.4 s (under the 5 s per-call backstop); the server ends
    it after ``idle_s`` (default ``eval_timeout_s`` = 1 s) of sleep in total, so a generation
    of it and three valid candidates takes honest time + idle_s, not the 10 s backstop."""
    sleeper = _cand("_t = _imp('time')\n", "    _t.sleep(0.4)\n    return 1.0\n")
    good = load_candidate(SEED_REWARD_SOURCE)
    t0 = time.perf_counter()
    honest = pool.evaluate_many([good, good], batch)
    honest_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    out = pool.evaluate_many([sleeper, good, good, good], batch)
    gen_s = time.perf_counter() - t0
    assert all(r.ok for r in honest + out[1:])
    assert out[0].error.kind == "timeout" and "without computing" in out[0].error.message
    assert gen_s < 2 * honest_s + 1.0 + 2.0, (gen_s, honest_s)
    _seed_ok(pool, batch, ref)


@pytest.mark.skipif(not IS_ROOT, reason="RLIMIT_NPROC binds only for the per-slot uid")
def test_training_profile_caps_threads(tmp_path):
    """Finding 7: a confined training process (threads allowed) cannot start more than its
    task cap (RLIMIT_NPROC of its slot's uid, soft and hard)."""
    import subprocess
    import sys

    code = (
        "import threading, time, resource\n"
        "from evonav.rewards.confine import confine\n"
        f"confine(uid=300990, write_dirs=[{str(tmp_path)!r}], allow_threads=True, max_tasks=8,"
        " spare_fds=8)\n"
        "try:\n    resource.setrlimit(resource.RLIMIT_NPROC, (10**6, 10**6))\n"
        "except (OSError, ValueError):\n    pass\n"
        "n = 0\nev = threading.Event()\n"
        "try:\n"
        "    for _ in range(64):\n"
        "        threading.Thread(target=ev.wait, daemon=True).start(); n += 1\n"
        "except RuntimeError:\n    pass\n"
        "ev.set()\nprint(n)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, cwd=str(os.path.dirname(os.path.dirname(__file__))))
    assert out.returncode == 0, out.stderr[-2000:]
    assert 0 < int(out.stdout.split()[-1]) < 8, out.stdout
