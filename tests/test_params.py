from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from evonav.params import PRESETS, deep_update, load_params, load_preset, preset_path, use_preset


def _shape(d):
    """Nested key structure of a params dict (values replaced by their group-ness)."""
    return {k: _shape(v) if isinstance(v, dict) else None for k, v in d.items()}


def test_params_yaml_is_the_laptop_preset(repo_root: Path):
    assert (repo_root / "params.yaml").read_text() == (repo_root / "presets" / "laptop.yaml").read_text()
    assert load_params(repo_root / "params.yaml")["preset"] == "laptop"


@pytest.mark.parametrize("name", PRESETS)
def test_presets_share_one_structure(name: str):
    p = load_preset(name)
    assert p["preset"] == name
    assert _shape(p) == _shape(load_preset("laptop")), f"preset {name} has different keys than laptop"


def test_use_preset_copies_bytes(tmp_path: Path):
    target = tmp_path / "params.yaml"
    use_preset("smoke", target)
    assert target.read_text() == preset_path("smoke").read_text()
    assert yaml.safe_load(target.read_text())["preset"] == "smoke"


def test_unknown_preset_is_an_error():
    with pytest.raises(ValueError, match="unknown preset"):
        preset_path("huge")


def test_params_without_preset_key_is_an_error(tmp_path: Path):
    f = tmp_path / "p.yaml"
    f.write_text("sim: {human_num: 3}\n")
    with pytest.raises(ValueError, match="preset"):
        load_params(f)


def test_deep_update_does_not_mutate():
    base = {"a": {"b": 1, "c": 2}, "d": 3}
    out = deep_update(base, {"a": {"b": 5}})
    assert out == {"a": {"b": 5, "c": 2}, "d": 3}
    assert base["a"]["b"] == 1
