"""How the reward-design rows of a table are to be read, from the proposer that wrote them.

With ``llm.proposer: offline`` no language model writes a reward: EvoNav's stages use the
offline proposer (``offline-expert`` / ``offline-neutral``), Eureka and CARD the offline designer
(``offline:evonav-offline-rd-N``), both editing reward genomes from the same component library,
each from its own method's feedback. Those rows then compare *search procedures* (loop
structure, selection, what feedback is read and how it is turned into edits), not LLMs.
:func:`table_note` writes that sentence for a table from the search stages' ``metrics.json``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping, Sequence

from evonav.sim.config import SETTINGS

#: Method label (as in the main table) -> the search stages whose metrics name its proposer.
SEARCH_STAGES: Mapping[str, tuple[str, ...]] = {"EvoNav": ("stage1", "stage2", "stage3"),
                                                "Eureka": ("eureka",), "CARD": ("card",)}


def is_offline(proposer: str | None) -> bool:
    """Whether a stage's ``proposer`` label names a model-free proposer."""
    return bool(proposer) and str(proposer).startswith("offline")


def proposer_reading(proposer: str | None) -> str:
    """The reading of one proposer label: ``offline (no LLM): compares search procedures`` for
    an offline proposer or designer, ``LLM <model>`` for a model, ``unknown`` without one."""
    if not proposer:
        return "unknown"
    p = str(proposer)
    if is_offline(p):
        return f"offline, no LLM ({p}): compares search procedures, not LLMs"
    return f"LLM {p.split(':', 1)[1] if p.startswith('llm:') else p}"


def proposers_from(paths_of: Any) -> dict[str, list[str]]:
    """``{method: sorted proposer labels}`` from the ``metrics.json`` files ``paths_of(stage)``
    lists for each of a method's search stages (methods without any file are left out)."""
    out: dict[str, list[str]] = {}
    for method, stages in SEARCH_STAGES.items():
        names = set()
        for stage in stages:
            for p in paths_of(stage):
                if p.is_file():
                    try:
                        name = json.loads(p.read_text()).get("proposer")
                    except (ValueError, AttributeError):
                        name = None
                    if name:
                        names.add(str(name))
        if names:
            out[method] = sorted(names)
    return out


def search_proposers(root: str | Path = ".", settings: Sequence[str] = SETTINGS
                     ) -> dict[str, list[str]]:
    """``{method: sorted proposer labels}`` read from ``out/<stage>/<setting>/metrics.json`` of
    each method's search stages (methods without any file are left out)."""
    return proposers_from(lambda stage: [Path(root) / "out" / stage / s / "metrics.json"
                                         for s in settings])


def table_note(proposers: Mapping[str, Sequence[str]]) -> str:
    """A markdown note for a table whose reward-design rows come from ``proposers``
    (:func:`search_proposers`): which rows had no LLM and that they compare search procedures;
    empty when no row is offline."""
    offline = [m for m, names in proposers.items() if names and all(map(is_offline, names))]
    mixed = [m for m, names in proposers.items() if any(map(is_offline, names))
             and m not in offline]
    if not offline and not mixed:
        return ""
    rows = ", ".join(offline + mixed)
    labels = sorted({n for m in offline + mixed for n in proposers[m] if is_offline(n)})
    text = (f"\nProposer: offline, no LLM, for {rows} ({', '.join(labels)}). These rows compare "
            "search procedures (each method's loop, selection and use of its own feedback, "
            "editing rewards from the same component library), not LLMs.")
    if mixed:
        text += f" {', '.join(mixed)} mixed offline and LLM search stages."
    return text + "\n"


__all__ = ["SEARCH_STAGES", "is_offline", "proposer_reading", "proposers_from", "search_proposers",
           "table_note"]
