from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from evonav.cli import available_stages, main


def test_help_runs(capsys):
    assert main([]) == 0
    assert "stage" in capsys.readouterr().out


def test_console_script_help():
    r = subprocess.run([sys.executable, "-m", "evonav", "--help"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "preset" in r.stdout


def test_stage_system_from_cli(tmp_path: Path, repo_root: Path):
    assert "system" in available_stages()
    out = tmp_path / "sys"
    assert main(["stage", "system", "--params", str(repo_root / "params.yaml"), "--outdir", str(out)]) == 0
    info = json.loads((out / "system.json").read_text())
    assert info["torch"]["version"].startswith("2.13")
    assert json.loads((out / "run.json").read_text())["stage"] == "system"


def test_unknown_stage_is_reported(capsys):
    assert main(["stage", "nope"]) == 2
    assert "unknown stage" in capsys.readouterr().err
