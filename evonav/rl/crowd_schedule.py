"""Crowd-size schedules of a training (no torch import: configs build them): phases of crowd
sizes by env-steps, their spec forms, and the seed of each crowd group. The env and the
curriculum callback that use them are in :mod:`evonav.rl.crowd` (see its docstring).

A phase starts at an absolute env-step count (``600000``) or at a share of the training's
env-steps (``"20%"``); a schedule uses one kind. A relative schedule is made absolute for one
training by :meth:`CrowdSchedule.resolve`, so the same spec serves a 0.8M and a 3M training.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np


@dataclass(frozen=True)
class CrowdPhase:
    """From ``start`` env-steps on, ``mix`` = ((human_num, share), ...), sizes ascending.
    ``relative``: ``start`` is a fraction in [0, 1) of the training's env-steps."""

    start: int | float
    mix: tuple[tuple[int, float], ...]
    relative: bool = False

    @property
    def start_text(self) -> str:
        return f"{self.start * 100:g}%" if self.relative else str(int(self.start))

    def counts(self, num_envs: int) -> tuple[tuple[int, int], ...]:
        """Envs per crowd size for ``num_envs`` envs (largest remainder; every size with a
        positive share gets at least one env while envs last)."""
        shares = np.array([s for _, s in self.mix], float)
        raw = shares / shares.sum() * num_envs
        n = np.floor(raw).astype(int)
        n[(n == 0) & (shares > 0)] = 1
        while n.sum() > num_envs:
            n[int(np.argmax(n))] -= 1
        order = np.argsort(-(raw - np.floor(raw)), kind="stable")
        for i in order:
            if n.sum() >= num_envs:
                break
            n[i] += 1
        return tuple((h, int(c)) for (h, _), c in zip(self.mix, n) if c > 0)


@dataclass(frozen=True)
class CrowdSchedule:
    """Phases of crowd sizes by env-steps (see the module docstring)."""

    phases: tuple[CrowdPhase, ...]

    def __post_init__(self) -> None:
        if not self.phases:
            raise ValueError("a crowd schedule needs at least one phase")
        if self.phases[0].start != 0:
            raise ValueError("the first crowd phase must start at 0 env-steps")
        starts = [p.start for p in self.phases]
        if starts != sorted(set(starts)):
            raise ValueError(f"crowd phase starts must increase strictly, got "
                             f"{[p.start_text for p in self.phases]}")
        if len({p.relative for p in self.phases}) > 1:
            raise ValueError("crowd phases start either all at env-steps or all at shares "
                             "('20%') of the training, not both")
        if self.relative and not all(0 <= p.start < 1 for p in self.phases):
            raise ValueError("relative crowd phase starts must lie in [0%, 100%)")
        for p in self.phases:
            if not p.mix or any(h < 1 or s <= 0 for h, s in p.mix):
                raise ValueError(f"crowd phase {p}: human_num >= 1 and shares > 0 needed")

    @property
    def relative(self) -> bool:
        """Whether the phases start at shares of the training (see :meth:`resolve`)."""
        return self.phases[0].relative

    def resolve(self, total_steps: int) -> "CrowdSchedule":
        """This schedule with absolute starts for a training of ``total_steps`` env-steps (a
        share rounds to the nearest env-step; phases that land on the same step keep the last);
        an absolute schedule is returned as is."""
        if not self.relative:
            return self
        by_start: dict[int, CrowdPhase] = {}
        for p in self.phases:
            st = int(round(p.start * int(total_steps)))
            by_start[st] = CrowdPhase(st, p.mix)
        return CrowdSchedule(tuple(by_start[k] for k in sorted(by_start)))

    @property
    def max_human_num(self) -> int:
        return max(h for p in self.phases for h, _ in p.mix)

    @property
    def final_human_num(self) -> int:
        """The largest crowd of the last phase (the density the training ends at)."""
        return max(h for h, _ in self.phases[-1].mix)

    def phase_at(self, env_steps: int) -> int:
        """Index of the phase in force after ``env_steps`` env-steps (absolute schedules only:
        :meth:`resolve` a relative one first)."""
        if self.relative:
            raise ValueError("a relative crowd schedule has no phase at an env-step count: "
                             "resolve(total_steps) it first")
        return max(i for i, p in enumerate(self.phases) if p.start <= env_steps)

    def to_spec(self) -> list[dict[str, Any]]:
        """The JSON form (crowd sizes as string keys, so it survives a JSON round trip as is)."""
        return [{"from": p.start_text if p.relative else int(p.start),
                 "humans": {str(h): float(s) for h, s in p.mix}} for p in self.phases]

    def label(self) -> str:
        return ";".join(f"{p.start_text}:" + ",".join(f"{h}={s:g}" for h, s in p.mix)
                        for p in self.phases)


def _phase(start: Any, humans: Any) -> CrowdPhase:
    if isinstance(humans, Mapping):
        mix = {int(h): float(s) for h, s in humans.items()}
    elif isinstance(humans, (int, np.integer)):
        mix = {int(humans): 1.0}
    else:
        raise ValueError(f"crowd phase humans must be a number or {{human_num: share}}, got {humans!r}")
    text = str(start).strip()
    if text.endswith("%"):
        return CrowdPhase(float(text[:-1]) / 100.0, tuple(sorted(mix.items())), relative=True)
    return CrowdPhase(int(float(text)), tuple(sorted(mix.items())))


def _schedule(phases: list[CrowdPhase]) -> CrowdSchedule:
    """The schedule of ``phases``; a start of 0 counts as 0 % in a relative schedule."""
    if any(p.relative for p in phases):
        phases = [CrowdPhase(0.0, p.mix, relative=True) if not p.relative and p.start == 0 else p
                  for p in phases]
    return CrowdSchedule(tuple(phases))


def parse_schedule(spec: Any) -> CrowdSchedule | None:
    """A :class:`CrowdSchedule` from a spec (module docstring); None / "" / [] -> None (train at
    the simulator config's own ``human_num``)."""
    if spec is None or isinstance(spec, CrowdSchedule):
        return spec
    if isinstance(spec, str):
        spec = spec.strip()
        if not spec:
            return None
        phases = []
        for part in spec.split(";"):
            start, _, rest = part.partition(":")
            if not rest:
                raise ValueError(f"crowd spec {part!r}: expected 'from:humans'")
            mix: dict[int, float] = {}
            for item in rest.split(","):
                h, _, s = item.partition("=")
                mix[int(h)] = float(s) if s else 1.0
            phases.append(_phase(start, mix))
        return _schedule(phases)
    if isinstance(spec, Sequence):
        if not spec:
            return None
        return _schedule([_phase(p["from"], p["humans"]) for p in spec])
    raise TypeError(f"crowd schedule must be a string, a list of phases or None, got {spec!r}")


def crowd_spec(value: Any, name: str = "crowd") -> list[dict[str, Any]] | None:
    """A params value as the JSON spec of its schedule (None when unset); a bad value raises
    ``ValueError`` naming the param."""
    try:
        sched = parse_schedule(value)
    except (ValueError, TypeError, KeyError) as e:
        raise ValueError(f"{name}: {e}") from None
    return None if sched is None else sched.to_spec()


def group_seed(seed: int, phase: int, group: int) -> int:
    """The seed stream of crowd group ``group`` in phase ``phase`` of training seed ``seed``."""
    return int(np.random.SeedSequence([int(seed), int(phase), int(group)]).generate_state(1)[0])


__all__ = ["CrowdPhase", "CrowdSchedule", "parse_schedule", "crowd_spec", "group_seed"]
