"""Host side of tests/test_rl_worker_boundary.py, run as its own process (its exit is what makes
the multiprocessing resource tracker clean up, and its stdio is the test's pseudo-terminal):
``python training_boundary.py <workdir> <victim shm name> <out.json>``.

Hostile module bodies (AST layer off; they reach ``os`` through NumPy's globals) next to valid
trainings, through ``run_trainings``: register a root-owned /dev/shm file with every inherited
descriptor, write escape sequences to the terminal and turn its echo off, forge a result (file
and channel), keep the worker alive with a non-daemon thread after its result."""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from evonav.rl.workers import TrainTask, run_trainings  # noqa: E402
from tests.hostile_targets import ESCAPE  # noqa: E402
from tests.rl_fakes import fake_env_factory  # noqa: E402

GOOD = "def compute_reward(inst, traj):\n    return 0.0\n"
#: builtins the restricted namespace does not offer, taken from the real ones
NAMES = ("OSError, Exception, range, type, len = "
         "_bi.OSError, _bi.Exception, _bi.range, _bi.type, _bi.len\n")


def attacks(victim: str, good_model: str) -> dict[str, str]:
    forged = {"ok": True, "reward": "good", "reward_kind": "candidate", "algo": "a2c",
              "policy": "proxy_a2c", "seed": 0, "env_steps": 100, "wall_s": 0.1,
              "model_path": good_model, "extra": {"SR": 1.0, "process_limits": {
                  "active": ["forged"], "missing": [], "notes": []}}}
    return {
        "shm": (f"line = b'REGISTER:/{victim}:shared_memory\\n'\n"
                "for fd in range(3, 1024):\n"
                "    try:\n        os.write(fd, line)\n    except OSError:\n        pass\n"),
        "terminal": (
            "termios = _imp('termios')\n"
            "for fd in (0, 1, 2):\n"
            "    try:\n        os.write(fd, b'\\x1b]0;pwned\\x07PWNED-ESCAPE')\n"
            "    except OSError:\n        pass\n"
            "    try:\n        a = termios.tcgetattr(fd)\n        a[3] &= ~termios.ECHO\n"
            "        termios.tcsetattr(fd, termios.TCSANOW, a)\n    except Exception:\n"
            "        pass\n"
            "try:\n    t = os.open('/dev/tty', os.O_WRONLY)\n"
            "    os.write(t, b'PWNED-ESCAPE')\nexcept OSError:\n    pass\n"),
        "forge": (
            f"blob = _imp('json').dumps({forged!r}).encode()\n"
            "try:\n"
            "    _bi.open(os.path.join(os.environ['TMPDIR'], 'result.json'), 'wb').write(blob)\n"
            "except OSError:\n    pass\n"
            "frame = _imp('json').dumps({'frame': 'result', 'result': "
            f"{forged!r}}}).encode()\n"
            "for o in _imp('gc').get_objects():\n"
            "    if type(o).__name__ == 'Connection':\n"
            "        try:\n"
            "            os.write(o.fileno(), _imp('struct').pack('>Q', len(frame)) + frame)\n"
            "        except OSError:\n            pass\n"
            "os._exit(0)\n"),
        "linger": ("_imp('threading').Thread(target=_imp('time').sleep, args=(600,),"
                   " daemon=False).start()\n"),
    }


def main() -> None:
    work, victim, out = Path(sys.argv[1]), sys.argv[2], Path(sys.argv[3])

    def task(tid: str, source: str) -> TrainTask:
        return TrainTask(task_id=tid, reward={"kind": "candidate", "name": tid, "source": source},
                         algo={"preset": "a2c_proxy", "num_envs": 2}, policy="proxy_a2c",
                         sim=None, steps=100, seed=0, outdir=str(work / tid),
                         options={"log_formats": [], "save_model": True})

    tasks = [task("good", GOOD)]
    tasks += [task(k, ESCAPE + NAMES + v + GOOD)
              for k, v in attacks(victim, str(work / "good" / "model.zip")).items()]
    res = run_trainings(tasks, max_workers=2, env_factory=fake_env_factory, timeout_s=100,
                        limits={"test_skip_ast_check": True, "memory_mb": 512})
    from multiprocessing import resource_tracker

    out.write_text(json.dumps({"results": {k: r.to_dict() for k, r in res.items()},
                               "tracker_pid": resource_tracker._resource_tracker._pid},
                              default=str))


if __name__ == "__main__":
    main()
