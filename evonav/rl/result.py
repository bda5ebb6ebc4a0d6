"""The record of one training: :class:`TrainResult` (outcome, cost, learning curve; written as
``train_result.json`` into the run folder and read back by the checkpoints of
:mod:`evonav.rl.workers`) and :func:`set_failure`, which records a candidate's failure in it.
"""

from __future__ import annotations

import traceback
from dataclasses import asdict, dataclass, field, fields
from typing import Any, Mapping


@dataclass
class TrainResult:
    """Outcome and cost of one training.

    Attributes:
        ok: False when the training ended with a failure.
        reward: reward label; reward_kind: "builtin" / "candidate".
        algo, policy: algorithm and policy preset names.
        seed: training seed.
        env_steps: env-steps actually taken (all envs together).
        wall_s, cpu_s: wall-clock and process CPU seconds (all threads) of the training.
        gpu_s: GPU-seconds held (the wall time of a training on a CUDA device, else 0); the
            cost stage prices GPU-hours from it.
        device: torch device used.
        model_path: saved model (None on failure or when not saved).
        outdir: run folder.
        curve: learning curve rows (see :data:`CURVE_COLUMNS`).
        failure: ``{"kind", "message", "env_steps"}`` when ok is False.
    """

    ok: bool
    reward: str
    reward_kind: str
    algo: str
    policy: str
    seed: int
    env_steps: int = 0
    wall_s: float = 0.0
    cpu_s: float = 0.0
    gpu_s: float = 0.0
    device: str = "cpu"
    model_path: str | None = None
    outdir: str | None = None
    curve: list[dict[str, float]] = field(default_factory=list)
    failure: dict[str, Any] | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def steps_per_s(self) -> float:
        return self.env_steps / self.wall_s if self.wall_s > 0 else float("nan")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "TrainResult":
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in known})

    @classmethod
    def failed(cls, kind: str, message: str, *, reward: str = "?", reward_kind: str = "?",
               algo: str = "?", policy: str = "?", seed: int = -1, **kw: Any) -> "TrainResult":
        """A result that records a failure before or outside training (e.g. a crashed worker)."""
        return cls(ok=False, reward=reward, reward_kind=reward_kind, algo=algo, policy=policy,
                   seed=seed, failure={"kind": kind, "message": message, "env_steps": 0}, **kw)


def set_failure(result: TrainResult, err: BaseException, env_steps: int) -> None:
    """Mark ``result`` failed with ``err`` (a ``CandidateError``: its kind, message and
    detail) after ``env_steps`` env-steps."""
    result.ok = False
    result.failure = {
        "kind": str(getattr(err, "kind", type(err).__name__)),
        "message": str(getattr(err, "message", None) or err),
        "env_steps": int(env_steps),
        "detail": str(getattr(err, "detail", "")
                      or "".join(traceback.format_exception_only(type(err), err)).strip()),
    }


__all__ = ["TrainResult", "set_failure"]
