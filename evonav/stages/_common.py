"""Helpers shared by the search stages (persistent, resumable output folders; inputs)."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

from evonav.search.population import Individual, check_measured


#: Params that change where or how a run is executed but not its results: a folder made with
#: other values of these is still resumed (e.g. switching ``llm.mode`` to ``replay``).
RESULT_NEUTRAL: dict[str, tuple[str, ...]] = {
    "llm": ("mode", "replay_dir", "timeout_s", "max_retries", "concurrency", "api_key_env"),
    "stage1": ("workers", "on_few_valid"),
    "stage2": ("workers", "backend", "ray_address", "flat_obs"),
    "stage3": ("workers", "backend", "ray_address", "flat_obs"),
}

#: Params whose default leaves results as they were before the param existed: left out of the
#: fingerprint at that value only (another value changes results, and the fingerprint).
DEFAULT_NEUTRAL: dict[str, dict[str, Any]] = {
    "stage2": {"bf16": False},
    "stage3": {"bf16": False},
}


def _at_default(group: str, key: str, value: Any) -> bool:
    d = DEFAULT_NEUTRAL.get(group, {})
    return key in d and type(value) is type(d[key]) and value == d[key]


def fingerprint(params: Mapping[str, Any], groups: Iterable[str], files: Iterable[Path] = ()) -> str:
    """Hash of the named params groups (less their :data:`RESULT_NEUTRAL` keys and the
    :data:`DEFAULT_NEUTRAL` keys at their default) plus the bytes of input files."""
    picked = {}
    for g in groups:
        v = params.get(g)
        if isinstance(v, Mapping):
            v = {k: x for k, x in v.items()
                 if k not in RESULT_NEUTRAL.get(g, ()) and not _at_default(g, k, x)}
        picked[g] = v
    h = hashlib.sha256(json.dumps(picked, sort_keys=True, default=repr).encode())
    for f in files:
        h.update(Path(f).read_bytes())
    return h.hexdigest()[:16]


def prepare_persistent_folder(outdir: Path, fp: str, log: Callable[[str], None]) -> None:
    """Keep a resumable folder made with the same fingerprint; clear one made otherwise.

    The stages' outs are DVC ``persist: true`` so a killed run can resume; a folder left by other
    settings or inputs must not be resumed from."""
    marker = outdir / "fingerprint.txt"
    if marker.exists() and marker.read_text().strip() != fp:
        log("output folder was made with other settings or inputs: starting afresh")
        for p in outdir.iterdir():
            if p.name == "log.txt":
                continue
            shutil.rmtree(p) if p.is_dir() else p.unlink()
    outdir.mkdir(parents=True, exist_ok=True)
    marker.write_text(fp + "\n")


def with_setting(params: Mapping[str, Any], setting: str | None) -> dict[str, Any]:
    """``params`` for one setting's run of a search stage (DVC ``foreach``): ``sim.setting`` is
    set, and ``{setting}`` in the stages' path params (``stage1.dataset``, ``stage2.input``,
    ``stage3.input``) is filled in. ``setting`` None = the first of ``settings``."""
    import copy

    from evonav.sim.config import SETTINGS

    p = copy.deepcopy(dict(params))
    setting = setting or (p.get("settings") or ["random"])[0]
    if setting not in SETTINGS:
        raise ValueError(f"unknown setting {setting!r}; expected one of {SETTINGS}")
    p["sim"] = {**dict(p.get("sim") or {}), "setting": setting}
    for group, key in (("stage1", "dataset"), ("stage2", "input"), ("stage3", "input")):
        g = p.get(group)
        if isinstance(g, dict) and isinstance(g.get(key), str):
            g[key] = g[key].format(setting=setting)
    p["setting"] = setting
    return p


def load_ranked_population(path: str | Path, n: int | None = None) -> list[Individual]:
    """The ranked candidates a previous stage wrote to ``population.json`` (best first).

    Raises:
        InvalidHandoffError: a candidate among the first ``n`` failed or was never measured.
    """
    d = json.loads(Path(path).read_text())
    pop = [Individual.from_dict(c) for c in d["candidates"]]
    pop = pop[:n] if n else pop
    check_measured(pop, str(path))
    return pop
