"""Which reward a training uses: :class:`RewardSpec` (a builtin reward of the simulator, or an
LLM candidate run through the reward sandbox) and :func:`build_reward`, which turns a spec into
what the env's ``reward=`` argument takes.

A candidate is compiled into the calling process by :func:`build_reward`
(:class:`~evonav.rewards.sandbox.GuardedReward`); in a training worker that process is confined
first (:func:`evonav.rl.confinement.confine_training`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, Literal, Mapping


@dataclass(frozen=True)
class RewardSpec:
    """Which reward the env uses during training.

    Attributes:
        kind: "builtin" (a reward the simulator ships, e.g. CrowdNav++'s) or "candidate" (code
            defining ``compute_reward(inst, traj)``, run through the sandbox).
        name: builtin reward name, or a label for the candidate (recorded in results).
        source: candidate source code (kind "candidate"; or give ``path``).
        path: file holding the candidate source.
        limits: sandbox limits (dict of the reward runtime's limit fields); None = its defaults.
        components: name of a function returning ``(total, {name: value})`` whose components
            are logged during training (:mod:`evonav.rl.components`); None = no logging.
    """

    kind: Literal["builtin", "candidate"] = "builtin"
    name: str = "crowdnav"
    source: str | None = None
    path: str | None = None
    limits: Mapping[str, Any] | None = None
    components: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in ("builtin", "candidate"):
            raise ValueError(f"RewardSpec.kind must be 'builtin' or 'candidate', got {self.kind!r}")
        if self.kind == "candidate" and not (self.source or self.path):
            raise ValueError("a candidate RewardSpec needs 'source' or 'path'")
        if not isinstance(self.name, str) or not self.name:
            raise ValueError("RewardSpec.name must be a non-empty string")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["limits"] = dict(self.limits) if self.limits is not None else None
        if d["components"] is None:
            d.pop("components")  # keeps older task fingerprints (checkpoints) valid
        return d

    def candidate_source(self) -> str:
        """The candidate's code (reads ``path`` if no ``source``)."""
        if self.source:
            return self.source
        if not self.path:
            raise ValueError("RewardSpec has no source or path")
        return Path(self.path).read_text()


def as_reward_spec(spec: RewardSpec | str | Mapping[str, Any]) -> RewardSpec:
    """Accept a RewardSpec, a dict of its fields, or a string: ``"builtin:<name>"`` / a builtin
    name, or ``"file:<path>"`` for a candidate file."""
    if isinstance(spec, RewardSpec):
        return spec
    if isinstance(spec, str):
        if spec.startswith("file:"):
            p = spec[5:]
            return RewardSpec(kind="candidate", name=Path(p).stem, path=p)
        name = spec[8:] if spec.startswith("builtin:") else spec
        return RewardSpec(kind="builtin", name=name)
    if isinstance(spec, Mapping):
        known = {f.name for f in fields(RewardSpec)}
        bad = set(spec) - known
        if bad:
            raise ValueError(f"unknown RewardSpec keys: {sorted(bad)}")
        return RewardSpec(**dict(spec))
    raise TypeError(f"reward spec must be RewardSpec, str or dict, got {type(spec).__name__}")


def candidate_error_types() -> tuple[type[BaseException], ...]:
    """The reward runtime's ``CandidateError`` (empty tuple if that module is not available)."""
    try:
        from evonav.rewards.errors import CandidateError
    except ImportError:  # pragma: no cover - the reward runtime is part of the package
        return ()
    return (CandidateError,)


def build_reward(spec: RewardSpec) -> Any:
    """What the env's ``reward=`` argument takes: the builtin name, or a ``GuardedReward``."""
    if spec.kind == "builtin":
        return spec.name
    from evonav.rewards.loader import load_candidate
    from evonav.rewards.sandbox import GuardedReward

    if spec.components:
        from evonav.rl.components import ComponentReward

        lim = None if spec.limits is None else limits_obj(spec.limits)
        return ComponentReward(spec.candidate_source(), spec.components, lim)
    cand = load_candidate(spec.candidate_source())
    if spec.limits is None:
        return GuardedReward(cand)
    return GuardedReward(cand, limits_obj(spec.limits))


def limits_obj(limits: Mapping[str, Any] | Any) -> Any:
    """Turn a dict into the sandbox's limits object (passes objects through)."""
    if not isinstance(limits, Mapping):
        return limits
    from evonav.rewards import sandbox

    cls = getattr(sandbox, "SandboxLimits", None) or getattr(sandbox, "Limits", None)
    return cls(**dict(limits)) if cls is not None else dict(limits)


__all__ = ["RewardSpec", "as_reward_spec", "candidate_error_types", "build_reward", "limits_obj"]
