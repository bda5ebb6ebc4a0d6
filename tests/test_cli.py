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


def test_stage_error_is_one_message_without_traceback(tmp_path, repo_root, monkeypatch, capsys):
    """A stage that stops with a stated reason (StageError) exits 1 with that reason and where
    the details are; --traceback re-raises it. Any other exception is not caught."""
    import sys
    import types

    import pytest

    from evonav.stages._errors import StageError

    fake = types.ModuleType("evonav.stages.system")

    def run(params, outdir):
        raise StageError("only 1 valid candidate, stage2 needs 4")

    fake.run = run
    monkeypatch.setitem(sys.modules, "evonav.stages.system", fake)
    args = ["stage", "system", "--params", str(repo_root / "params.yaml"), "--outdir", str(tmp_path)]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert "stopped: only 1 valid candidate" in err and "Traceback" not in err
    assert f"{tmp_path}/log.txt" in err
    with pytest.raises(StageError):
        main(args + ["--traceback"])

    def boom(params, outdir):
        raise ValueError("a bug")

    fake.run = boom
    with pytest.raises(ValueError):
        main(args)
