"""Load an SB3 ``model.zip`` written by a training worker without unpickling anything from it.

SB3 stores every class attribute that is not plain JSON (policy class, spaces, schedules, the last
observation, ...) as a base64 cloudpickle blob under ``":serialized:"`` in the zip's ``data`` JSON,
and ``BaseAlgorithm.load`` unpickles each one unless the key is in ``custom_objects``. A worker runs
LLM-written reward code, so its ``model.zip`` is untrusted input for the host. This loader:

1. reads the archive itself, with size bounds, and parses ``data`` with :func:`json.loads` only;
2. replaces EVERY ``":serialized:"`` entry with an object we build: policy class and
   ``policy_kwargs`` from the :class:`~evonav.rl.policies.PolicyConfig` (as the algorithm's own
   constructor completes them at training time), observation / action spaces parsed from the
   human-readable fields SB3 writes next to the blob (strict regexes, ``Box`` only; a model
   trained on flat observations: the flat ``Box`` rebuilt from the layout in its readable
   extractor kwargs, :mod:`evonav.rl.flatobs`), constant
   schedules (only inference is needed), and ``None`` / empty containers for rollout state;
   a serialized key we do not know raises :class:`UnsafeModelError` (never unpickled);
3. hands SB3 an in-memory copy of the archive whose ``data`` holds no ``":serialized:"`` entry at
   all, and only ``policy.pth`` / ``policy.optimizer.pth``, which SB3 2.9 loads with
   ``torch.load(weights_only=True)``; ``pytorch_variables.pth`` (empty for PPO / A2C /
   RecurrentPPO) is read here with ``weights_only=True`` and must be empty.

Then the stored weights must match the architecture built from the policy config exactly
(``set_parameters(exact_match=True)``), so a wrong config is a clear error, not a silent mix.
"""

from __future__ import annotations

import io
import json
import os
import pickle
import re
import zipfile
from collections import deque
from typing import Any

import numpy as np

DATA_MAX_BYTES = 16 << 20  # the data JSON of our models is ~20 kB
PTH_MAX_BYTES = 1 << 30
MAX_ROLLOUT = 1 << 20  # n_steps * n_envs: the rollout buffer SB3 allocates on load
STATE_FILES = ("policy.pth", "policy.optimizer.pth")
ALLOWED_FILES = frozenset({"data", "pytorch_variables.pth", "_stable_baselines3_version",
                           "system_info.txt", *STATE_FILES})
# serialized keys -> how we replace them (see _replacements); anything else is refused
ROLLOUT_STATE = {"_last_obs": None, "_last_episode_starts": None, "_last_original_obs": None,
                 "_last_lstm_states": None}
BUFFERS = ("ep_info_buffer", "ep_success_buffer")
SCHEDULES = ("lr_schedule", "clip_range", "clip_range_vf")
#: ``learning_rate`` is pickled when it is a schedule (``AlgoConfig.lr_anneal``: SB3's
#: ``LinearSchedule``); it is replaced by its readable start value, never unpickled.
KNOWN_SERIALIZED = frozenset({"policy_class", "policy_kwargs", "observation_space", "action_space",
                              "rollout_buffer_class", "learning_rate", *ROLLOUT_STATE, *BUFFERS,
                              *SCHEDULES})

_BOX = re.compile(r"'(\w+)': Box\(([-+\w.]+), ([-+\w.]+), \((\d+(?:, \d+)*,?)\), (float32|float64)\)")
_CONST = re.compile(r"ConstantSchedule\(val=([-+\w.]+)\)")


class UnsafeModelError(ValueError):
    """The model file holds something the safe loader will not deserialise or cannot rebuild."""


class _Constant:
    """Constant schedule ``progress_remaining -> value`` (picklable, no closure)."""

    def __init__(self, value: float) -> None:
        self.value = float(value)

    def __call__(self, _progress_remaining: float) -> float:
        return self.value

    def __repr__(self) -> str:
        return f"Constant({self.value})"


#: Largest model file read at all (the training worker's file-size cap).
MODEL_MAX_BYTES = 2 << 30


def _read_archive(path: str | os.PathLike) -> dict[str, bytes]:
    """The six files of the model zip. The file itself is read as untrusted data
    (:mod:`evonav.untrusted`): a symlink (e.g. to another training's model or a root-only file),
    a FIFO or a file over :data:`MODEL_MAX_BYTES` is refused, never followed or waited on."""
    from evonav.untrusted import open_path

    try:
        fobj = os.fdopen(open_path(path, MODEL_MAX_BYTES), "rb")
    except OSError as e:
        raise UnsafeModelError(f"{path}: refused: {e}") from None
    try:
        with fobj, zipfile.ZipFile(fobj) as zf:
            infos = zf.infolist()
            names = [i.filename for i in infos]
            bad = sorted(set(names) - ALLOWED_FILES)
            if bad:
                raise UnsafeModelError(f"{path}: unexpected files in model zip: {bad}")
            if len(names) != len(set(names)):
                raise UnsafeModelError(f"{path}: duplicate entries in model zip")
            out = {}
            for i in infos:
                limit = DATA_MAX_BYTES if i.filename == "data" else PTH_MAX_BYTES
                if i.file_size > limit:
                    raise UnsafeModelError(f"{path}: {i.filename} is {i.file_size} bytes (> {limit})")
                with zf.open(i) as f:
                    blob = f.read(limit + 1)
                if len(blob) > limit:
                    raise UnsafeModelError(f"{path}: {i.filename} is larger than {limit} bytes")
                out[i.filename] = blob
    except zipfile.BadZipFile as e:
        raise UnsafeModelError(f"{path} is not a zip file") from e
    missing = [n for n in ("data", *STATE_FILES) if n not in out]
    if missing:
        raise UnsafeModelError(f"{path}: model zip lacks {missing}")
    return out


def _float(s: Any, what: str) -> float:
    try:
        return float(s)
    except (TypeError, ValueError) as e:
        raise UnsafeModelError(f"cannot read {what} from {s!r}") from e


def observation_space_from_json(entry: dict[str, Any]) -> Any:
    """Rebuild a ``Dict`` of ``Box`` spaces from the readable ``spaces`` repr SB3 stores (the
    blob is ignored). Each Box needs uniform scalar bounds (as our simulator's spaces have)."""
    from gymnasium import spaces

    text = entry.get("spaces") if isinstance(entry, dict) else None
    if not isinstance(text, str) or "gymnasium.spaces.dict.Dict" not in str(entry.get(":type:")):
        raise UnsafeModelError("observation_space is not a readable gymnasium Dict space")
    inner = text.strip()
    if not (inner.startswith("{") and inner.endswith("}")):
        raise UnsafeModelError(f"cannot parse observation space {text!r}")
    inner = inner[1:-1]
    matches = list(_BOX.finditer(inner))
    if not matches or ", ".join(m.group(0) for m in matches) != inner:
        raise UnsafeModelError(f"observation space is not a Dict of uniform-bound Boxes: {text!r}")
    out = {}
    for m in matches:
        key, lo, hi, shape, dtype = m.groups()
        shp = tuple(int(x) for x in shape.replace(" ", "").split(",") if x)
        out[key] = spaces.Box(_float(lo, key), _float(hi, key), shp, np.dtype(dtype))
    return spaces.Dict(out)


def action_space_from_json(entry: dict[str, Any]) -> Any:
    """Rebuild a ``Box`` action space from the readable ``low`` / ``high`` / ``_shape`` / ``dtype``."""
    from gymnasium import spaces

    if not isinstance(entry, dict) or "gymnasium.spaces.box.Box" not in str(entry.get(":type:")):
        raise UnsafeModelError("action_space is not a readable gymnasium Box")
    shape, dtype = entry.get("_shape"), entry.get("dtype")
    if (not isinstance(shape, list) or not all(isinstance(x, int) and x > 0 for x in shape)
            or dtype not in ("float32", "float64")):
        raise UnsafeModelError(f"cannot read action space shape/dtype {shape!r} {dtype!r}")
    n = int(np.prod(shape))
    bounds = []
    for k in ("low", "high"):
        s = entry.get(k)
        vals = [_float(x, f"action_space.{k}") for x in str(s).strip("[]").split()] if s else []
        if len(vals) != n:
            raise UnsafeModelError(f"action_space.{k} {s!r} does not have {n} values")
        bounds.append(np.array(vals, dtype=dtype).reshape(shape))
    return spaces.Box(bounds[0], bounds[1], tuple(shape), np.dtype(dtype))


def _schedule(entry: Any, fallback: float | None) -> Any:
    m = _CONST.fullmatch(str(entry.get("value_schedule", ""))) if isinstance(entry, dict) else None
    if m:
        return _Constant(_float(m.group(1), "schedule"))
    return _Constant(float("nan") if fallback is None else fallback)


def _readable_mismatch(ours: dict[str, Any], entry: dict[str, Any]) -> list[str]:
    """Keys whose readable form in the file (written by SB3's ``data_to_json``: the value if it is
    JSON-serialisable, else its ``str``) differs from what the policy config builds."""
    from stable_baselines3.common.save_util import is_json_serializable

    return [k for k, v in ours.items() if k in entry
            and entry[k] != (json.loads(json.dumps(v)) if is_json_serializable(v) else str(v))
            and not _same_evonav_class(v, entry[k])]


_CLASS_TEXT = re.compile(r"^<class '(evonav(?:\.[A-Za-z_][A-Za-z0-9_]*)+)\.([A-Za-z_][A-Za-z0-9_]*)'>$")


def _same_evonav_class(ours: Any, text: Any) -> bool:
    """True when ``text`` names one of our own classes by an older module path that still
    resolves to ``ours`` (e.g. a model saved before the extractor moved from ``rl.policies`` to
    ``rl.extractor``, which re-exports it). Only ``evonav.*`` modules are looked up: importing
    our own package runs no code from the file."""
    if not isinstance(ours, type) or not isinstance(text, str):
        return False
    m = _CLASS_TEXT.match(text)
    if m is None or m.group(2) != ours.__name__:
        return False
    import importlib

    try:
        return getattr(importlib.import_module(m.group(1)), m.group(2), None) is ours
    except ImportError:
        return False


def flat_layout(data: dict[str, Any], path: Any) -> Any:
    """The :class:`~evonav.rl.flatobs.ObsLayout` of a model trained on flat observations (its
    observation space is a ``Box``; the layout is the readable JSON in its extractor kwargs), or
    None for a Dict-observation model."""
    entry = data.get("observation_space")
    if not (isinstance(entry, dict) and "gymnasium.spaces.box.Box" in str(entry.get(":type:"))):
        return None
    from evonav.rl.flatobs import ObsLayout

    pk = data.get("policy_kwargs")
    fek = pk.get("features_extractor_kwargs") if isinstance(pk, dict) else None
    if not isinstance(fek, dict) or "layout" not in fek:
        raise UnsafeModelError(f"{path}: Box observation space without a flat-observation layout")
    try:
        return ObsLayout.from_json(fek["layout"])
    except (TypeError, ValueError) as e:
        raise UnsafeModelError(f"{path}: unreadable flat-observation layout: {e}") from e


def flat_space_checked(layout: Any, data: dict[str, Any], path: Any) -> Any:
    """The flat ``Box`` of ``layout``, checked against the shape and dtype the file records."""
    entry = data["observation_space"]
    space = layout.flat_space()
    if entry.get("_shape") != list(space.shape) or entry.get("dtype") != str(space.dtype):
        raise UnsafeModelError(f"{path}: observation space {entry.get('_shape')} "
                               f"{entry.get('dtype')} does not match its layout {space}")
    return space


def _replacements(data: dict[str, Any], cls: Any, policy: Any, path: Any) -> dict[str, Any]:
    from evonav.rl.policies import policy_spec

    serialized = {k for k, v in data.items() if isinstance(v, dict) and ":serialized:" in v}
    unknown = sorted(serialized - KNOWN_SERIALIZED)
    if unknown:
        raise UnsafeModelError(f"{path}: refusing unknown pickled entries {unknown} in model data")
    missing = sorted({"policy_class", "observation_space", "action_space"} - set(data))
    if missing:
        raise UnsafeModelError(f"{path}: model data lacks {missing}")
    # plain JSON values go onto the model's __dict__ (as SB3 does): none may shadow a method
    shadow = sorted(k for k in set(data) - serialized
                    if k.startswith("__") or callable(getattr(cls, k, None)))
    if shadow:
        raise UnsafeModelError(f"{path}: model data would overwrite methods {shadow}")
    steps = [data.get(k, 1) for k in ("n_steps", "n_envs", "batch_size")]
    if not all(type(x) is int and 0 < x for x in steps) or steps[0] * steps[1] > MAX_ROLLOUT:
        raise UnsafeModelError(f"{path}: implausible n_steps / n_envs / batch_size {steps}")
    layout = flat_layout(data, path)
    pol, kw = policy_spec(policy, layout)
    # the algorithm's constructor completes policy_kwargs (A2C adds RMSprop) and resolves the
    # policy name; build_model passes the same, so this equals what training saved
    template = cls(pol, env=None, policy_kwargs=kw, _init_setup_model=False)
    rep: dict[str, Any] = {"policy_class": template.policy_class,
                           "policy_kwargs": dict(template.policy_kwargs),
                           "rollout_buffer_class": None}
    if "policy_kwargs" in data and isinstance(data["policy_kwargs"], dict):
        bad = _readable_mismatch(rep["policy_kwargs"], data["policy_kwargs"])
        if bad:
            raise UnsafeModelError(f"{path}: model was saved with other policy_kwargs {bad} than "
                                   f"policy config {policy.name!r} builds")
    rep["observation_space"] = (observation_space_from_json(data.get("observation_space"))
                                if layout is None else flat_space_checked(layout, data, path))
    rep["action_space"] = action_space_from_json(data.get("action_space"))
    rep.update(ROLLOUT_STATE)
    for k in BUFFERS:
        rep[k] = deque(maxlen=int(data.get("_stats_window_size", 100) or 100))
    lr = data.get("learning_rate")
    if isinstance(lr, dict):  # a pickled schedule: its start from the readable fields, or NaN
        lr = _float(lr.get("start", "nan"), "learning_rate") if "start" in lr else float("nan")
        rep["learning_rate"] = lr
    rep["lr_schedule"] = _schedule(data.get("lr_schedule"), lr if isinstance(lr, float) else None)
    for k in ("clip_range", "clip_range_vf"):
        if k in serialized:
            rep[k] = _schedule(data[k], None)
    # only keys the file has (SB3 would otherwise add attributes the class never had)
    return {k: v for k, v in rep.items() if k in data}


def safe_load(cls: Any, path: str | os.PathLike, policy: Any, device: str = "cpu") -> Any:
    """Load ``path`` as ``cls`` (PPO / A2C / RecurrentPPO) for ``policy`` (a PolicyConfig)
    without running pickle on anything in the file. Raises :class:`UnsafeModelError`."""
    import torch as th

    files = _read_archive(path)
    try:
        data = json.loads(files["data"].decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise UnsafeModelError(f"{path}: model data is not JSON: {e}") from e
    if not isinstance(data, dict):
        raise UnsafeModelError(f"{path}: model data is not a JSON object")
    custom = _replacements(data, cls, policy, path)
    clean = {k: (None if k in custom else v) for k, v in data.items()}
    if any(isinstance(v, dict) and ":serialized:" in v for v in clean.values()):  # not reachable
        raise UnsafeModelError(f"{path}: a pickled entry was left unreplaced")
    if "pytorch_variables.pth" in files:
        try:
            pv = th.load(io.BytesIO(files["pytorch_variables.pth"]), map_location="cpu",
                         weights_only=True)
        except (pickle.UnpicklingError, RuntimeError, EOFError) as e:
            raise UnsafeModelError(f"{path}: pytorch_variables.pth is not plain tensors: {e}") from e
        if pv not in (None, {}):
            raise UnsafeModelError(f"{path}: unexpected pytorch variables {sorted(pv)[:5]}")
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr("data", json.dumps(clean))
        for name in STATE_FILES:
            zf.writestr(name, files[name])
    buf.seek(0)
    try:
        return cls.load(buf, device=device, custom_objects=custom)
    except pickle.UnpicklingError as e:  # torch weights_only refused a non-tensor object
        raise UnsafeModelError(f"{path}: state dict is not plain tensors: {e}") from e
    except (RuntimeError, KeyError, ValueError) as e:  # state_dict / optimizer mismatch
        raise UnsafeModelError(f"{path}: weights do not fit policy config {policy.name!r}: {e}") from e


__all__ = ["UnsafeModelError", "safe_load", "observation_space_from_json", "action_space_from_json",
           "KNOWN_SERIALIZED"]
