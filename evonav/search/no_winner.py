"""When a reward-design search (Eureka, CARD) ends without one measured reward (issue 26, item 7).

A search that never got a valid, trained reward has no winner to hand to the final protocol. It
says why, the way Stage I does when too few candidates are valid (:mod:`evonav.search.handoff`):
how many answers were tried, the failure kinds with one example each, where the transcript is and
what to change. The record ``best/no_valid_reward.json`` sits where ``best/reward.py`` would be,
so a final-evaluation stage that looks for the winner finds the reason instead
(:func:`record_for`).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any, Sequence

from evonav.runrecord import write_json

#: The record's file name, next to where ``reward.py`` would be.
RECORD = "no_valid_reward.json"

#: Accepted values of ``<method>.on_few_valid``.
ON_FEW_VALID = ("fail", "continue")


def error_kind(error: str | None) -> str:
    """The kind of a ``"<kind>: <message>"`` error text (``syntax``, ``no_function``,
    ``exception``, ...); ``"error"`` when the text has no such prefix."""
    m = re.match(r"\s*([a-z_]+):", str(error or ""))
    return m.group(1) if m else "error"


def failure_digest(failures: Sequence[tuple[str, str]], top: int = 5) -> list[dict[str, Any]]:
    """``[{kind, count, example_id, example}]`` of ``(id, error text)`` pairs, most common kind
    first (ties by name); the example is the first failure of that kind."""
    groups: dict[str, list[tuple[str, str]]] = {}
    for cid, err in failures:
        groups.setdefault(error_kind(err), []).append((cid, str(err or "")))
    rows = sorted(groups.items(), key=lambda kv: (-len(kv[1]), kv[0]))[:top]
    return [{"kind": k, "count": len(v), "example_id": v[0][0], "example": v[0][1][:300]}
            for k, v in rows]


def message(method: str, stage: str, answers: int, failures: Sequence[tuple[str, str]],
            transcript: Path | None, more: str) -> str:
    """The refusal text. ``more``: the method's own knobs for more tries (e.g.
    ``"eureka.samples or eureka.iterations"``)."""
    lines = [f"The {method} search ended without a valid reward: none of its {answers} "
             f"answer(s) gave reward code that loaded, passed the smoke test and trained "
             f"({len(failures)} failure(s) recorded). Most common failures:"]
    for r in failure_digest(failures):
        lines.append(f"  - {r['kind']} x{r['count']}, e.g. {r['example_id']}: {r['example']}")
    if not failures:
        lines.append("  - (no candidate was produced)")
    if transcript is not None:
        lines.append(f"Transcript: {transcript}")
    lines.append(f"What to change: a model that writes Python code (llm.model) or the offline "
                 f"proposer (llm.proposer: offline); a larger llm.max_tokens if answers were "
                 f"cut off; more tries ({more}); or set {stage}.on_few_valid: continue to finish "
                 f"without a winner (final_{stage} then stops saying so).")
    return "\n".join(lines)


def write_record(outdir: Path, *, method: str, stage: str, setting: str, text: str,
                 answers: int, failures: Sequence[tuple[str, str]],
                 transcript: Path | None) -> Path:
    """Replace ``outdir/best/reward.py`` + ``meta.json`` by ``best/no_valid_reward.json``."""
    best = Path(outdir) / "best"
    best.mkdir(parents=True, exist_ok=True)
    for f in ("reward.py", "meta.json"):
        (best / f).unlink(missing_ok=True)
    path = best / RECORD
    write_json(path, {"method": method, "stage": stage, "setting": setting,
                      "answers_tried": int(answers), "failed": len(failures),
                      "failure_kinds": failure_digest(failures),
                      "transcript": str(transcript) if transcript is not None else None,
                      "message": text})
    return path


def clear_record(outdir: Path) -> None:
    (Path(outdir) / "best" / RECORD).unlink(missing_ok=True)


def record_for(reward_path: str | Path) -> Path | None:
    """The no-winner record beside a missing ``reward_path`` (None if there is none)."""
    p = Path(reward_path).parent / RECORD
    return p if p.is_file() else None


def check_on_few_valid(value: Any, group: str) -> str:
    v = str(value if value is not None else "fail")
    if v not in ON_FEW_VALID:
        raise ValueError(f"{group}.on_few_valid must be 'fail' or 'continue', got {value!r}")
    return v


__all__ = ["RECORD", "ON_FEW_VALID", "error_kind", "failure_digest", "message", "write_record",
           "clear_record", "record_for", "check_on_few_valid"]
