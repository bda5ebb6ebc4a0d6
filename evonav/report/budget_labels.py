"""Row labels that state a learned row's training budget when it departs from the final one.

Every learned row of the main table and the ablation retrains at one stated final budget, K
env-steps per training (``final_eval.train_steps``; null = the recipe's K3, the selection
budget). A row whose recorded ``train_steps`` differ from it gets them in its label, with the
reason its ``final_eval.methods`` entry gives (``budget_note``), e.g.
``DS-RNN (equal CPU = 100k env-steps)``; without a note,
``X (50k env-steps; final budget 800k)``. The labels are built from the recorded runs and the
config, never written by hand.
"""

from __future__ import annotations

from typing import Any, Iterable, Mapping


def fmt_steps(n: int) -> str:
    """Env-steps in short form: 1024 -> ``1,024``, 100000 -> ``100k``, 10000000 -> ``10M``,
    4480000 -> ``4.48M``."""
    n = int(n)
    if n >= 1_000_000 and n % 10_000 == 0:
        return f"{n / 1e6:g}M"
    if n >= 1000 and n % 1000 == 0:
        return f"{n // 1000}k"
    return f"{n:,}"


def stated_final_budget(params: Mapping[str, Any]) -> int | None:
    """The final budget K (env-steps per training) of ``params``: ``final_eval.train_steps``, or
    the recipe group's (``final_eval.recipe``, default ``stage3``) ``train_steps`` when null;
    None when neither is there."""
    fe = params.get("final_eval")
    if not isinstance(fe, Mapping):
        return None
    v = fe.get("train_steps")
    if v is None:
        v = (params.get(fe.get("recipe") or "stage3") or {}).get("train_steps")
    return int(v) if v is not None else None


def budget_notes(params: Mapping[str, Any]) -> dict[str, str]:
    """``{row label: budget_note}`` of the ``final_eval.methods`` entries that give one.

    Raises:
        ValueError: a ``budget_note`` that is not text (or null)."""
    table = ((params.get("final_eval") or {}).get("methods") or {})
    out: dict[str, str] = {}
    for key, d in table.items():
        note = (d or {}).get("budget_note")
        if note is None:
            continue
        if not isinstance(note, str) or not note.strip():
            raise ValueError(f"final_eval.methods.{key}.budget_note must be text or null, got {note!r}")
        out[str(d.get("label", key))] = note.strip()
    return out


def row_label(label: str, steps: Iterable[Any], final: int | None,
              note: str | None = None) -> str:
    """``label``, or ``label`` with its budget when its recorded ``steps`` (env-steps per training)
    are not exactly the final budget ``final``; unknown steps or no stated budget: ``label``."""
    got = sorted({int(s) for s in steps if s is not None and s == s})
    if final is None or not got or got == [int(final)]:
        return label
    k = "/".join(fmt_steps(s) for s in got)
    if note:
        return f"{label} ({note} = {k} env-steps)"
    return f"{label} ({k} env-steps; final budget {fmt_steps(final)})"


def budget_line(final: int | None, episodes: Iterable[Any] = ()) -> str:
    """One sentence for a table's head: the final budget and the test episodes per row."""
    eps = sorted({int(e) for e in episodes if e is not None and e == e})
    e = (f" E = {'/'.join(str(x) for x in eps)} test episodes per learned row and H." if eps else "")
    if final is None:
        return "Final budget not stated (no final_eval params)." + e
    return (f"Every learned row trains {fmt_steps(final)} env-steps per training seed (the "
            f"final budget, final_eval.train_steps) unless its label states another budget." + e)


__all__ = ["fmt_steps", "stated_final_budget", "budget_notes", "row_label", "budget_line"]
