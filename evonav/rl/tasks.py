"""A training task of :mod:`evonav.rl.workers` and its checkpoint file.

:class:`TrainTask` holds the arguments of one :func:`~evonav.rl.train.train_candidate` call and
its fingerprint; :func:`result_meta` gives the fields of a failed task's
:class:`~evonav.rl.train.TrainResult`. Checkpoints: every finished task (success or failure) is
written to ``checkpoint_dir/<task_id>.json`` together with the task's fingerprint
(:func:`save_checkpoint`); :func:`load_checkpoint` returns it only while the fingerprint matches,
and :func:`infrastructure_failure` tells which stored failures are worth retrying.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

from evonav.rl.train import TrainResult, as_reward_spec

#: Values of ``TrainTask.device``.
DEVICES = ("cpu", "cuda", "auto")

_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,127}$")


@dataclass(frozen=True)
class TrainTask:
    """One training to run: the arguments of :func:`~evonav.rl.train.train_candidate`.

    Attributes:
        task_id: unique, file-name safe id (letters, digits, ``_ . -``); names the checkpoint.
        reward: reward spec (RewardSpec fields as a dict, or a builtin name).
        algo, policy: preset names or dicts of config fields.
        sim: SimConfig fields (dict) or None for defaults.
        steps, seed: env-steps and training seed.
        outdir: run folder of this training.
        options: extra keyword arguments of ``train_candidate`` (``log_formats``, ``device``,
            ``save_model``, ``curve_rows``).
        device: torch device of the training, "cpu" | "cuda" | "auto" (an explicit
            ``options["device"]`` wins). On the Ray backend with GPUs, "cpu" becomes "auto".
        flat_obs: train on flat observations (:mod:`evonav.rl.flatobs`; speed only).
        bf16: bf16 autocast of the attention extractor (:mod:`evonav.rl.precision`; changes
            the numbers: part of the fingerprint when true).
        crowd: crowd sizes during training (:mod:`evonav.rl.crowd` spec: mixed densities and / or
            a curriculum); None = every env at ``sim["human_num"]``. Part of the fingerprint
            when set.
    """

    task_id: str
    reward: Mapping[str, Any] | str
    algo: str | Mapping[str, Any]
    policy: str | Mapping[str, Any]
    sim: Mapping[str, Any] | None
    steps: int
    seed: int
    outdir: str
    options: Mapping[str, Any] = field(default_factory=dict)
    device: str = "cpu"
    flat_obs: bool = False
    bf16: bool = False
    crowd: Any = None

    def __post_init__(self) -> None:
        from evonav.rl.crowd_schedule import parse_schedule

        if self.crowd is not None:  # validated early, in the parent; kept as its JSON spec
            sched = parse_schedule(self.crowd)
            object.__setattr__(self, "crowd", None if sched is None else sched.to_spec())
        for k in ("flat_obs", "bf16"):
            if not isinstance(getattr(self, k), bool):
                raise ValueError(f"TrainTask.{k} must be true or false, got {getattr(self, k)!r}")
        if self.device not in DEVICES:
            raise ValueError(f"TrainTask.device must be one of {DEVICES}, got {self.device!r}")
        if not isinstance(self.task_id, str) or not _ID_RE.match(self.task_id):
            raise ValueError(f"task_id must be file-name safe (letters, digits, _ . -), got "
                             f"{self.task_id!r}")
        allowed = {"log_formats", "device", "save_model", "curve_rows"}
        bad = set(self.options) - allowed
        if bad:
            raise ValueError(f"TrainTask.options has unknown keys {sorted(bad)}; allowed {sorted(allowed)}")
        as_reward_spec(self.reward)  # validates early, in the parent

    def train_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for ``train_candidate`` beyond the positional ones."""
        flags: dict[str, Any] = {k: True for k in ("flat_obs", "bf16") if getattr(self, k)}
        if self.crowd is not None:
            flags["crowd"] = self.crowd
        return {"device": self.device, **flags, **dict(self.options)}

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        if not isinstance(self.reward, str):
            d["reward"] = as_reward_spec(self.reward).to_dict()
        return d

    def fingerprint(self) -> str:
        """SHA-256 of the task's full content (a changed task never reuses an old checkpoint).
        The default device ("cpu"), ``flat_obs`` false, ``bf16`` false and ``crowd`` None are
        left out, so checkpoints from before those fields still match."""
        d = self.to_dict()
        if d.get("device") == "cpu":
            d.pop("device")
        for k in ("flat_obs", "bf16", "crowd"):
            if not d.get(k):
                d.pop(k, None)
        blob = json.dumps(d, sort_keys=True, default=repr)
        return hashlib.sha256(blob.encode()).hexdigest()


def result_meta(task: TrainTask) -> dict[str, Any]:
    """The :class:`~evonav.rl.train.TrainResult` fields of ``task`` (reward name and kind,
    algo, policy, seed, outdir), for results made outside the training (failures)."""
    spec = as_reward_spec(task.reward)
    pol = task.policy if isinstance(task.policy, str) else str(task.policy.get("name", "?"))
    algo = task.algo if isinstance(task.algo, str) else str(task.algo.get("algo", task.algo.get("preset", "?")))
    return dict(reward=spec.name, reward_kind=spec.kind, algo=algo, policy=pol, seed=int(task.seed),
                outdir=task.outdir)


# ------------------------------------------------------------------------------ checkpoints

#: Failure kinds of the machinery, not of the reward: the worker died or its result was unreadable
#: ("crash"), or the worker itself failed with a builtin reward / its confinement was refused
#: ("internal"). Together with the training's wall-clock "timeout" (machine load decides it, and
#: ``timeout_s`` is no part of a task's fingerprint) they are worth retrying, see
#: :func:`infrastructure_failure`.
INFRA_KINDS = ("crash", "internal")

#: ``failure["limit"]`` of a training killed at its wall-clock limit (``timeout_s``).
WALL_CLOCK_LIMIT = "training_wall_clock"


def infrastructure_failure(failure: Mapping[str, Any] | None) -> bool:
    """Whether a failed training's ``failure`` dict says the infrastructure failed (retry it),
    rather than the candidate (deterministic: its code raised, returned a wrong type or NaN, ran
    one reward call past its budget, or the training ran out of its memory allowance, which
    the task's limits fix). True for :data:`INFRA_KINDS` and for the wall-clock ``"timeout"``
    of the whole training; False for None and every other kind."""
    if not failure:
        return False
    kind = failure.get("kind")
    if kind in INFRA_KINDS:
        return True
    return kind == "timeout" and (failure.get("limit") == WALL_CLOCK_LIMIT
                                  or str(failure.get("message", "")).startswith(
                                      "training ran past its"))  # records before the marker


def checkpoint_path(checkpoint_dir: str | os.PathLike, task: TrainTask) -> Path:
    return Path(checkpoint_dir) / f"{task.task_id}.json"


def load_checkpoint(checkpoint_dir: str | os.PathLike, task: TrainTask, *,
                    retry_failed: Callable[[Mapping[str, Any]], bool] | None = None
                    ) -> TrainResult | None:
    """The stored result of ``task`` if its checkpoint exists and matches the task, else None.
    A corrupt checkpoint file is ignored (the task runs again and overwrites it), and so is a
    stored failure for which ``retry_failed(failure)`` is true (e.g.
    :func:`infrastructure_failure`)."""
    p = checkpoint_path(checkpoint_dir, task)
    if not p.is_file():
        return None
    try:
        d = json.loads(p.read_text())
        if d.get("fingerprint") != task.fingerprint():
            return None
        res = TrainResult.from_dict(d["result"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if not res.ok and retry_failed is not None and retry_failed(res.failure or {}):
        return None
    return res


def save_checkpoint(checkpoint_dir: str | os.PathLike, task: TrainTask, result: TrainResult) -> Path:
    from evonav.runrecord import write_json

    p = checkpoint_path(checkpoint_dir, task)
    write_json(p, {"task_id": task.task_id, "fingerprint": task.fingerprint(),
                   "task": task.to_dict(), "result": result.to_dict()})
    return p


__all__ = ["TrainTask", "DEVICES", "result_meta", "INFRA_KINDS", "WALL_CLOCK_LIMIT",
           "infrastructure_failure", "checkpoint_path", "load_checkpoint", "save_checkpoint"]
