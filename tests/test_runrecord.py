from __future__ import annotations

import json
from pathlib import Path

import pytest

from evonav.runrecord import start_run, write_json


def test_run_json_has_provenance(tmp_path: Path):
    out = tmp_path / "a" / "b"
    with start_run(out, stage="demo", params={"preset": "smoke", "x": 1}) as run:
        run.seeds["search"] = 7
        run.log("hello")
        run.path("sub", "f.txt").write_text("x")
    rec = json.loads((out / "run.json").read_text())
    assert rec["stage"] == "demo" and rec["status"] == "ok" and rec["preset"] == "smoke"
    assert rec["params"] == {"preset": "smoke", "x": 1}
    assert rec["seeds"] == {"search": 7}
    assert rec["wall_s"] >= 0 and rec["cpu_s"] >= 0
    assert rec["packages"]["numpy"] and rec["host"]["cpu_count"] >= 1
    assert "commit" in rec["git"]
    assert "hello" in (out / "log.txt").read_text()


def test_failed_run_still_writes_run_json(tmp_path: Path):
    with pytest.raises(RuntimeError):
        with start_run(tmp_path, stage="demo", params={"preset": "smoke"}):
            raise RuntimeError("boom")
    rec = json.loads((tmp_path / "run.json").read_text())
    assert rec["status"].startswith("failed: RuntimeError: boom")


def test_write_json_is_atomic(tmp_path: Path):
    f = tmp_path / "x.json"
    write_json(f, {"a": 1})
    assert json.loads(f.read_text()) == {"a": 1}
    assert not list(tmp_path.glob("*.tmp"))


def test_run_json_records_the_kernels(tmp_path: Path):
    """run.json says which float kernels ran (docs/fidelity.md "What reproduces where")."""
    import subprocess
    import sys

    import torch

    from evonav.kernels import kernel_info, kernel_key

    with start_run(tmp_path, stage="t", params={"preset": "smoke"}):
        pass
    comp = json.loads((tmp_path / "run.json").read_text())["compute"]
    assert comp["cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert comp["torch"] == torch.__version__ and comp["blas"] == "mkl" and comp["mkl"]
    assert comp["cpu"]["vendor"] and isinstance(comp["cpu"]["flags"], list)
    key = kernel_key()
    assert key.startswith(f"torch={torch.__version__};cap={comp['cpu_capability']};")
    # a process that never imported torch says so instead of importing it
    out = subprocess.run([sys.executable, "-c", "import json, sys; from evonav.kernels import "
                          "kernel_info; i = kernel_info(); print(json.dumps([i['torch'], "
                          "'torch' in sys.modules]))"], capture_output=True, text=True, check=True)
    assert json.loads(out.stdout) == ["not imported by this process", False]
    # a kernel switch is part of the key
    env_key = subprocess.run([sys.executable, "-c", "from evonav.kernels import kernel_key; "
                              "print(kernel_key())"], capture_output=True, text=True, check=True,
                             env={**__import__("os").environ, "ATEN_CPU_CAPABILITY": "default"})
    assert "cap=DEFAULT" in env_key.stdout and "ATEN_CPU_CAPABILITY=default" in env_key.stdout
    assert kernel_info(import_torch=True)["cpu"] == comp["cpu"]
