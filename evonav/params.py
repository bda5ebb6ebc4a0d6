"""Parameters and presets.

``params.yaml`` (repository root) is the single source of every value a DVC stage depends on,
grouped by stage. Presets are complete parameter files in ``presets/``; switching preset copies one
over ``params.yaml`` (``evonav preset smoke``), which DVC sees as changed params.

``load_params`` returns the plain dict; stages take the groups they need.
"""

from __future__ import annotations

import copy
import os
from pathlib import Path
from typing import Any, Mapping

import yaml

PRESETS = ("smoke", "laptop", "workstation", "paper")


def repo_root() -> Path:
    """The repository root: $EVONAV_ROOT, else the nearest parent of the CWD holding params.yaml
    and presets/, else the parent of the installed package (editable install)."""
    env = os.environ.get("EVONAV_ROOT")
    if env:
        return Path(env).resolve()
    cwd = Path.cwd().resolve()
    for p in (cwd, *cwd.parents):
        if (p / "params.yaml").is_file() and (p / "presets").is_dir():
            return p
    return Path(__file__).resolve().parents[1]


def presets_dir() -> Path:
    return repo_root() / "presets"


def load_yaml(path: str | os.PathLike) -> dict[str, Any]:
    with open(path) as f:
        data = yaml.safe_load(f)
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
    return data


def load_params(path: str | os.PathLike = "params.yaml") -> dict[str, Any]:
    """Load a params file. A relative path is tried against the CWD, then the repo root."""
    p = Path(path)
    if not p.is_absolute() and not p.exists():
        p = repo_root() / p
    params = load_yaml(p)
    if "preset" not in params:
        raise ValueError(f"{p}: missing top-level 'preset' key")
    return params


def preset_path(name: str) -> Path:
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    return presets_dir() / f"{name}.yaml"


def load_preset(name: str) -> dict[str, Any]:
    return load_params(preset_path(name))


def use_preset(name: str, target: str | os.PathLike | None = None) -> Path:
    """Copy ``presets/<name>.yaml`` over ``params.yaml`` (byte for byte) and return the target."""
    src = preset_path(name)
    load_params(src)  # validate before overwriting
    dst = Path(target) if target else repo_root() / "params.yaml"
    dst.write_text(src.read_text())
    return dst


def deep_update(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    """Recursive dict merge (override wins); neither input is modified."""
    out = copy.deepcopy(dict(base))
    for k, v in override.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = deep_update(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def group(params: Mapping[str, Any], name: str) -> dict[str, Any]:
    """A stage's params group, with a clear error when absent."""
    if name not in params:
        raise KeyError(f"params has no '{name}' group (preset {params.get('preset')!r})")
    return dict(params[name])
