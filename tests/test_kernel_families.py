"""The float-sensitive tests hold under a second family of CPU kernels, in the same CI run.

The default suite runs with whatever kernels torch picks on this CPU (AVX2 on AMD EPYC, AVX-512
with AMX on Intel Xeon, ...). This test re-runs the modules that compare two code paths' floats
(:data:`MODULES`) in a subprocess under another family: ``ATEN_CPU_CAPABILITY=default`` (torch's
non-vectorised kernels) and ``MKL_ENABLE_INSTRUCTIONS=SSE4_2`` (MKL's oldest code path), so the
suite is shown not to depend on one kernel set's rounding. The pins of
``tests/fixtures/fp32_pins.json`` are keyed by kernel family, so under the second family they
are checked against that family's entry, or skipped when there is none.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: Modules whose tests compare floats between two code paths (batch shapes, layouts, impls).
MODULES = ("tests/test_rl_evaluate_fast.py", "tests/test_rl_bf16.py", "tests/test_rl_flatobs.py",
           "tests/test_rl_fast_extractor.py")
SECOND_FAMILY = {"ATEN_CPU_CAPABILITY": "default", "MKL_ENABLE_INSTRUCTIONS": "SSE4_2"}


def test_float_sensitive_tests_pass_under_a_second_kernel_family(tmp_path) -> None:
    import torch

    env = {**os.environ, **SECOND_FAMILY}
    probe = subprocess.run([sys.executable, "-c", "import torch; "
                            "print(torch.backends.cpu.get_cpu_capability())"],
                           capture_output=True, text=True, env=env, check=True)
    assert probe.stdout.strip() == "DEFAULT", probe.stdout  # the switch really took effect
    if torch.backends.cpu.get_cpu_capability() == "DEFAULT":
        pytest.skip("this process already runs the DEFAULT kernels: no second family to compare")
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                        "-o", "addopts=-m 'not slow and not ray and not llm'", *MODULES],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
    assert " passed" in r.stdout and " failed" not in r.stdout
