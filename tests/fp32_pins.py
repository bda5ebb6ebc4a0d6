"""The float32 pins of the bf16 option's off path, keyed by the kernels they were made with.

The claim "bf16 off is bit-identical to the code before the option" is checked two ways
(``tests/test_rl_bf16.py``):

1. **Same run, any machine**: :func:`old_code_digests` runs :func:`pin_values` on the code of
   commit :data:`BEFORE` (``git archive`` into a temporary folder, a subprocess whose
   ``sys.path`` puts it first) and the test compares with the current code in this process:
   same machine, same kernels, so exact equality is the right assertion everywhere.
2. **Pinned**: the fixture :data:`FIXTURE` holds SHA-256 digests per
   :func:`evonav.kernels.kernel_key` (torch version, CPU capability, vendor, ISA flags).
   Only the entry for this machine's key is compared; another key is skipped with the reason
   (other kernels may round differently). This still holds when git history is absent.

Regenerate (adds or replaces this machine's entry, computed on commit :data:`BEFORE`)::

    python -m tests.fp32_pins
"""

from __future__ import annotations

import json
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = Path(__file__).parent / "fixtures" / "fp32_pins.json"
#: The commit before the bf16 option existed.
BEFORE = "a91f877"

_RUN = """
import json, sys
sys.path[:0] = [{old!r}, {root!r}]
import torch
torch.set_num_threads(1)
import evonav
assert evonav.__file__.startswith({old!r}), evonav.__file__
from tests.test_rl_bf16 import digests, pin_values
print(json.dumps(digests(pin_values())))
"""


def old_tree(dest: Path, commit: str = BEFORE) -> Path:
    """Extract ``evonav/`` of ``commit`` into ``dest``; raises ``RuntimeError`` when git or the
    commit is not available (a shallow clone, an exported tarball)."""
    with tempfile.TemporaryFile() as tar:
        r = subprocess.run(["git", "-C", str(ROOT), "archive", commit, "evonav"], stdout=tar,
                           stderr=subprocess.PIPE, check=False)
        if r.returncode:
            raise RuntimeError(f"git archive {commit} failed: {r.stderr.decode(errors='replace')[:200]}")
        tar.seek(0)
        with tarfile.open(fileobj=tar) as tf:
            tf.extractall(dest, filter="data")
    return dest


def old_code_digests(commit: str = BEFORE) -> dict[str, str]:
    """:func:`pin_values` digests computed by the code of ``commit`` in a subprocess, one torch
    thread (see the module docstring)."""
    with tempfile.TemporaryDirectory() as d:
        old = old_tree(Path(d), commit)
        r = subprocess.run([sys.executable, "-c", _RUN.format(old=str(old), root=str(ROOT))],
                           capture_output=True, text=True, cwd=ROOT, check=False, timeout=600)
    if r.returncode:
        raise RuntimeError(f"the old code failed: {r.stderr[-2000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def load_pins() -> dict[str, dict]:
    """``{kernel_key: entry}`` of the fixture."""
    return json.loads(FIXTURE.read_text())["pins"]


def main() -> None:
    from evonav.kernels import kernel_info, kernel_key

    data = json.loads(FIXTURE.read_text()) if FIXTURE.exists() else {
        "about": "tests/fp32_pins.py", "made_from": BEFORE, "pins": {}}
    key = kernel_key()
    info = kernel_info(import_torch=True)
    data["pins"][key] = {"sha256": old_code_digests(), "cpu_model": info["cpu"]["model"],
                         "made_by": f"python -m tests.fp32_pins on commit {BEFORE}'s code"}
    FIXTURE.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
    print(f"{FIXTURE}: {key}")


if __name__ == "__main__":
    main()
