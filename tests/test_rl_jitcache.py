"""numba's cache in confined training processes (:mod:`evonav.rl.jitcache`): a kernel first
compiled after confinement works from memory instead of failing on the read-only cache folder.

Both tests use their own fresh copy of the code (a temp module, or a temp copy of the package
without any ``*.nbi``/``*.nbc``), so they do not depend on this machine's numba cache."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from evonav.rewards.confine import host_support

ROOT = Path(__file__).resolve().parents[1]
SUPPORT = host_support()

_KERNEL = "from numba import njit\n\n\n@njit(cache=True)\ndef add_one(x):\n    return x + 1\n"

#: argv: module folder, run folder, scratch folder, "fix" | "nofix". Decorates the kernel
#: unconfined (its cache folder is writable then), confines like a training worker, then
#: compiles it (numba saves the compiled code into the now read-only module folder).
_CHILD = r"""
import json, sys
mod, out, scratch, arm = sys.argv[1:5]
sys.path.insert(0, mod)
import jitkernel
import evonav.rl.jitcache as jc
from evonav.rl.train import _confine
if arm == "nofix":
    jc.readonly_jit_cache = lambda scratch_dir=None: {"patched": False, "cache_dir": None}
rep = _confine(None, outdir=out, write_dirs=[scratch])
res = {"active": rep["active"]}
try:
    res["value"] = jitkernel.add_one(41)
    res["again"] = jitkernel.add_one(1.5)  # a second type specialisation
except BaseException as e:
    res["error"] = type(e).__name__ + ": " + str(e)
res["skipped"] = jc.skipped_saves()
print(json.dumps(res))
"""


def _run_child(tmp_path: Path, arm: str) -> dict:
    mod, out, scratch = (tmp_path / arm / d for d in ("mod", "out", "scratch"))
    for d in (mod, out, scratch):
        d.mkdir(parents=True)
    (mod / "jitkernel.py").write_text(_KERNEL)
    p = subprocess.run([sys.executable, "-c", _CHILD, str(mod), str(out), str(scratch), arm],
                       capture_output=True, timeout=300, cwd=str(ROOT))
    assert p.returncode == 0, p.stderr.decode()[-3000:]
    return json.loads(p.stdout.decode().strip().splitlines()[-1])


@pytest.mark.skipif(not SUPPORT["landlock_abi"], reason="needs Landlock")
def test_kernel_compiled_after_confinement_runs_without_a_writable_cache(tmp_path):
    nofix = _run_child(tmp_path, "nofix")  # the failure the fix removes (guards the setup)
    assert "landlock" in nofix["active"], nofix
    assert "PermissionError" in nofix.get("error", ""), nofix
    fixed = _run_child(tmp_path, "fix")
    assert "error" not in fixed, fixed
    assert fixed["value"] == 42 and fixed["again"] == 2.5, fixed
    assert any(s.startswith("add_one:") for s in fixed["skipped"]), fixed
    assert not list((tmp_path / "fix" / "mod").rglob("*.nbc"))  # nothing written there


def test_readonly_jit_cache_is_idempotent_and_points_new_functions_at_scratch(tmp_path):
    code = ("import json, sys, numba; from numba.core import caching\n"
            "from evonav.rl.jitcache import readonly_jit_cache as r\n"
            "a = r(sys.argv[1]); f = caching.Cache.save_overload; b = r(sys.argv[1])\n"
            "print(json.dumps([a, b, caching.Cache.save_overload is f, numba.config.CACHE_DIR]))")
    p = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True,
                       timeout=120, cwd=str(ROOT))
    assert p.returncode == 0, p.stderr.decode()[-2000:]
    a, b, same, cache_dir = json.loads(p.stdout.decode().strip().splitlines()[-1])
    assert a["patched"] and b["patched"] and same
    assert cache_dir == str(tmp_path / "numba") == a["cache_dir"]


_TRAIN = r"""
import json, sys, tempfile
from pathlib import Path
import evonav
from evonav.rl.workers import TrainTask, run_trainings

if __name__ == "__main__":
    root = Path(sys.argv[1])
    algo = {"preset": "ppo_laptop", "num_envs": 2, "n_steps": 16, "n_minibatches": 1,
            "n_epochs": 1}
    good = "def compute_reward(inst, traj):\n    return 0.0\n"
    combos = {"crowdnav": ({"kind": "builtin", "name": "crowdnav"}, "crowdnav_laptop"),
              "dsrnn": ({"kind": "builtin", "name": "crowdnav_nopred"}, "dsrnn_laptop"),
              "cand": ({"kind": "candidate", "name": "cand", "source": good}, "crowdnav_laptop")}
    tasks = [TrainTask(task_id=k, reward=r, algo=algo, policy=p, sim={"human_num": 5}, steps=64,
                       seed=1, outdir=str(root / "runs" / k),
                       options={"log_formats": [], "save_model": False})
             for k, (r, p) in combos.items()]
    out = run_trainings(tasks, max_workers=1, timeout_s=600)
    print(json.dumps({"package": evonav.__file__, **{k: {
        "ok": r.ok, "failure": r.failure, "skipped": r.extra.get("jit_cache_skipped"),
        "active": (r.extra.get("process_limits") or {}).get("active")} for k, r in out.items()}}))
"""


@pytest.mark.slow
@pytest.mark.skipif(not SUPPORT["landlock_abi"], reason="needs Landlock")
def test_confined_trainings_of_final_eval_methods_run_from_a_fresh_copy(tmp_path):
    """CrowdNav++ (crowdnav), DS-RNN (crowdnav_nopred + dsrnn_laptop) and a candidate train
    confined with the real simulator from a package copy without numba cache files."""
    src = tmp_path / "src"
    shutil.copytree(ROOT / "evonav", src / "evonav",
                    ignore=shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc"))
    script = tmp_path / "train_fresh.py"
    script.write_text(_TRAIN)
    env = {**os.environ, "PYTHONPATH": str(src), "OMP_NUM_THREADS": "1"}
    p = subprocess.run([sys.executable, str(script), str(tmp_path)], capture_output=True,
                       timeout=900, cwd=str(tmp_path), env=env)
    assert p.returncode == 0, p.stderr.decode()[-3000:]
    out = json.loads(p.stdout.decode().strip().splitlines()[-1])
    assert out.pop("package").startswith(str(src)), "the fresh copy was not the one imported"
    for k, r in out.items():
        assert "landlock" in r["active"], (k, r)
        assert r["ok"], (k, r["failure"])
