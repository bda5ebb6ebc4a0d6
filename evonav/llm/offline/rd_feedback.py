"""Read the reward-design baselines' feedback texts back into numbers, for the offline designer.

The offline designer (:mod:`evonav.llm.offline.reward_design`) sees what a chat model sees: the
conversation text. Eureka's reward reflection and CARD's process / trajectory / preference
feedback are written by :mod:`evonav.llm.rd_prompts` templates from the loops' statistics; the
parsers here read those texts back:

* :func:`parse_eureka`: the per-component window values (mean per-step value per tenth of
  training), the task score and episode-length series, and the outcome-rates line;
* :func:`parse_card`: process feedback (success per log point, rates line, the highest- and
  lowest-return evaluation trajectories with their outcome and step lines) or preference
  feedback (TPE accuracy, the lowest-scoring success and the highest-scoring failure).

A text that is not such feedback gives None. The anchors are taken from the templates
themselves, so a changed template fails the tests rather than silently hiding the feedback.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Sequence

from evonav.llm import rd_prompts as P


def _anchor(template: str) -> str:
    """The fixed text a template starts with (up to its first placeholder)."""
    return template.split("$", 1)[0].strip()


EUREKA_ANCHOR = _anchor(P.EUREKA_FEEDBACK.template)
PROCESS_ANCHOR = _anchor(P.CARD_PROCESS.template)
PREFERENCE_ANCHOR = _anchor(P.CARD_PREFERENCE.template)
EUREKA_SYSTEM_ANCHOR = P.SYSTEM.template[:60]
CARD_SYSTEM_ANCHOR = P.CARD_SYSTEM.template[:60]

_NUM = r"-?(?:\d+(?:\.\d*)?|\.\d+)(?:e[-+]?\d+)?|-?inf|nan"
_RATE = re.compile(r"\b(SR|CR|TR)=(" + _NUM + r")")
_SERIES = re.compile(r"^(component (\S+)|total reward|task score \(success rate\)|"
                     r"episode length \(steps\)): \[([^\]]*)\]", re.M)
_STEP = re.compile(r"t=\s*(" + _NUM + r")s pos=\([^)]*\) to_goal=(" + _NUM + r") min_gap=("
                   + _NUM + r") reward=(" + _NUM + r")")
_POINT = re.compile(r"^- env-step \d+: success=(\S+) ", re.M)
_PROC_HEAD = re.compile(r"^(Highest|Lowest) return under your reward \((\w+), return (\S+)\):",
                        re.M)
_LOW_HEAD = re.compile(r"^The successful trajectory your reward scores lowest \(average "
                       r"per-step reward (\S+)\):", re.M)
_HIGH_HEAD = re.compile(r"^The failed trajectory \((\w+)\) your reward scores highest "
                        r"\(average per-step reward (\S+)\):", re.M)
_ACCURACY = re.compile(r"scored (\d+) successful and (\d+) failed trajectories.*?Only (\S+)% "
                       r"of the successful ones.*?at least (\S+)% is", re.S)


def _f(s: str) -> float:
    try:
        return float(s)
    except ValueError:
        return math.nan


def _floats(s: str) -> tuple[float, ...]:
    return tuple(x for x in (_f(p.strip()) for p in s.split(",") if p.strip())
                 if math.isfinite(x))


def parse_rates(text: str) -> dict[str, float]:
    """The ``SR=.. CR=.. TR=..`` values in ``text`` (the last occurrence of each)."""
    return {k: float(v) for k, v in _RATE.findall(text) if math.isfinite(_f(v))}


@dataclass(frozen=True)
class EurekaReflection:
    """Eureka's reward reflection read back: ``components`` maps a component name to its window
    values (mean per-step value per tenth of training); ``success`` the task-score windows
    (windows where no episode ended are absent, so it can be shorter); ``rates`` the outcome
    rates of the last window."""

    components: dict[str, tuple[float, ...]]
    total: tuple[float, ...] = ()
    success: tuple[float, ...] = ()
    ep_len: tuple[float, ...] = ()
    rates: dict[str, float] = field(default_factory=dict)


def parse_eureka(text: str) -> EurekaReflection | None:
    """The reflection in a Eureka feedback message, or None if ``text`` is not one."""
    if EUREKA_ANCHOR not in text:
        return None
    comps: dict[str, tuple[float, ...]] = {}
    other: dict[str, tuple[float, ...]] = {}
    for label, name, vals in _SERIES.findall(text):
        if name:
            comps[name] = _floats(vals)
        else:
            other[label.split(" ")[0]] = _floats(vals)
    return EurekaReflection(components=comps, total=other.get("total", ()),
                            success=other.get("task", ()), ep_len=other.get("episode", ()),
                            rates=parse_rates(text))


@dataclass(frozen=True)
class Trajectory:
    """One trajectory of CARD's feedback: outcome, score (return, or average per-step reward in
    preference feedback) and the step lines ``(time s, distance to goal, smallest gap, step
    reward)``."""

    outcome: str
    score: float
    steps: tuple[tuple[float, float, float, float], ...]

    @property
    def progress(self) -> float:
        """Distance to the goal covered between the first and the last step line."""
        return self.steps[0][1] - self.steps[-1][1] if self.steps else math.nan

    @property
    def closest(self) -> float:
        """The smallest gap to a person over the step lines (inf without people)."""
        return min((s[2] for s in self.steps), default=math.inf)


@dataclass(frozen=True)
class CardFeedback:
    """CARD's feedback read back. ``kind``: ``process`` (trained; ``success_points``, ``rates``,
    ``best`` / ``worst`` return trajectories) or ``preference`` (TPE failed; ``accuracy``,
    ``threshold``, ``n_success``, ``n_failure``, ``low_success``, ``high_failure``)."""

    kind: str
    rates: dict[str, float] = field(default_factory=dict)
    success_points: tuple[float, ...] = ()
    best: Trajectory | None = None
    worst: Trajectory | None = None
    accuracy: float | None = None
    threshold: float | None = None
    n_success: int = 0
    n_failure: int = 0
    low_success: Trajectory | None = None
    high_failure: Trajectory | None = None


def _block_after(text: str, end: int) -> tuple[tuple[float, float, float, float], ...]:
    """The step lines right after position ``end`` (up to the first blank line)."""
    rest = text[end:].lstrip("\n")
    block = rest.split("\n\n", 1)[0]
    return tuple((_f(a), _f(b), _f(c), _f(d)) for a, b, c, d in _STEP.findall(block))


def parse_card(text: str) -> CardFeedback | None:
    """CARD's process or preference feedback in ``text``, or None if it is neither."""
    if PREFERENCE_ANCHOR in text:
        m = _ACCURACY.search(text)
        lo, hi = _LOW_HEAD.search(text), _HIGH_HEAD.search(text)
        return CardFeedback(
            kind="preference",
            accuracy=_f(m.group(3)) / 100.0 if m else None,
            threshold=_f(m.group(4)) / 100.0 if m else None,
            n_success=int(m.group(1)) if m else 0, n_failure=int(m.group(2)) if m else 0,
            low_success=(Trajectory("success", _f(lo.group(1)), _block_after(text, lo.end()))
                         if lo else None),
            high_failure=(Trajectory(hi.group(1), _f(hi.group(2)), _block_after(text, hi.end()))
                          if hi else None))
    if PROCESS_ANCHOR in text:
        trajs = {h.group(1): Trajectory(h.group(2), _f(h.group(3)), _block_after(text, h.end()))
                 for h in _PROC_HEAD.finditer(text)}
        pts = tuple(_f(s) for s in _POINT.findall(text))
        return CardFeedback(kind="process", rates=parse_rates(text),
                            success_points=tuple(x for x in pts if math.isfinite(x)),
                            best=trajs.get("Highest"), worst=trajs.get("Lowest"))
    return None


def method_of(messages: Sequence[tuple[str, str]]) -> str | None:
    """``eureka`` / ``card`` from the conversation's system prompt (None when neither)."""
    for role, text in messages:
        if role == "system":
            if text.startswith(CARD_SYSTEM_ANCHOR):
                return "card"
            if text.startswith(EUREKA_SYSTEM_ANCHOR):
                return "eureka"
    return None


__all__ = ["EurekaReflection", "Trajectory", "CardFeedback", "parse_eureka", "parse_card",
           "parse_rates", "method_of"]
