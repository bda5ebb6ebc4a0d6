"""Memory of a refinement lineage (Stages II/III): which version to refine next, the noise of a
measurement, and the history table the proposer sees.

A lineage is the sequence of versions of one candidate, one per round. Every version is trained
and evaluated on ``n = E x len(train_seeds)`` episodes. A version is compared by its *quality*
``q = SR - CR`` (fractions, in [-1, 1]): an episode scores +1 on success, -1 on a collision, 0 on
a timeout, so ``q`` is the mean episode score and its standard error is
``se(q) = sqrt(((SR + CR) - q^2) / n)``. With E = 50 and SR around 0.5, se(SR) is about 0.07.

Which version the next refinement starts from is the keep rule's (:mod:`evonav.search.keep`,
params ``<stage>.keep_rule``). :func:`choose_base` is the ``revert_z`` rule: the latest version,
unless it is worse than the lineage's best by more than ``z`` standard errors of the
difference, ``q_best - q_latest > z * sqrt(se_best^2 + se_latest^2)`` (or it failed): then the
lineage *reverts* to its best version.
"""

from __future__ import annotations

import difflib
import math
import re
from dataclasses import dataclass
from typing import Mapping, Sequence

from evonav.llm.llm_proposer import METRIC_UNITS
from evonav.search.population import Individual

#: Units of the metric tuple, as shown to the proposer.
UNITS = METRIC_UNITS
COLUMNS = (("SR", "SR"), ("CR", "CR"), ("TR", "TR"), ("NT", "NT s"), ("PL", "PL m"),
           ("ITR", "ITR %"), ("SD", "SD m"))


def measured(ind: Individual) -> bool:
    return ind.failure is None and bool(ind.metrics)


def quality(m: Mapping[str, float]) -> float:
    """``SR - CR`` (fractions)."""
    return float(m.get("SR") or 0.0) - float(m.get("CR") or 0.0)


def quality_se(m: Mapping[str, float], n: int) -> float:
    """Standard error of :func:`quality` over ``n`` episodes."""
    sr, cr = float(m.get("SR") or 0.0), float(m.get("CR") or 0.0)
    var = max((sr + cr) - (sr - cr) ** 2, 0.0)
    return math.sqrt(var / max(n, 1))


def rate_se(p: float, n: int) -> float:
    """Standard error of a rate ``p`` over ``n`` episodes."""
    p = min(max(float(p), 0.0), 1.0)
    return math.sqrt(p * (1 - p) / max(n, 1))


@dataclass(frozen=True)
class Decision:
    """What the lineage refines next: ``base``; ``reverted`` when that is not the latest."""

    base: Individual
    reverted: bool
    reason: str


def best_version(versions: Sequence[Individual]) -> Individual | None:
    """The measured version with the highest quality (the later one on ties)."""
    ok = [(quality(v.metrics or {}), k, v) for k, v in enumerate(versions) if measured(v)]
    return max(ok, key=lambda t: (t[0], t[1]))[2] if ok else None


def choose_base(versions: Sequence[Individual], n: int, z: float = 1.0) -> Decision:
    """The version the next refinement starts from (see the module docstring)."""
    latest = versions[-1]
    best = best_version(versions)
    if best is None:
        return Decision(latest, False, "no version measured yet")
    if best is latest:
        return Decision(latest, False, "latest version is the lineage's best")
    if not measured(latest):
        return Decision(best, True, f"{latest.id} failed; back to the best version {best.id}")
    qb, ql = quality(best.metrics or {}), quality(latest.metrics or {})
    se = math.hypot(quality_se(best.metrics or {}, n), quality_se(latest.metrics or {}, n))
    if qb - ql > z * se:
        return Decision(best, True, f"{latest.id} is worse than {best.id} beyond the noise "
                                    f"(SR-CR {ql:.2f} vs {qb:.2f}, {z:g} x se = {z * se:.2f}); "
                                    f"reverted to {best.id}")
    return Decision(latest, False, f"{latest.id} within the noise of the best {best.id} "
                                   f"(SR-CR {ql:.2f} vs {qb:.2f}, {z:g} x se = {z * se:.2f}); kept")


_ASSIGN = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*=\s*(-?[0-9][0-9.eE+-]*)\s*(#.*)?$")


def edit_summary(old: str, new: str, limit: int = 6) -> str:
    """A short account of how ``new`` differs from ``old``: changed numeric constants
    (``name a -> b``) and the counts of other added / removed lines."""
    if old == new:
        return "no change (same code)"
    a = {m.group(1): m.group(2) for m in map(_ASSIGN.match, old.splitlines()) if m}
    b = {m.group(1): m.group(2) for m in map(_ASSIGN.match, new.splitlines()) if m}
    parts = [f"{k} {a[k]} -> {b[k]}" for k in a if k in b and a[k] != b[k]]
    parts += [f"new {k} = {b[k]}" for k in b if k not in a]
    parts += [f"dropped {k}" for k in a if k not in b]
    plus = minus = 0
    for line in difflib.unified_diff(old.splitlines(), new.splitlines(), lineterm="", n=0):
        if line.startswith(("+++", "---", "@@")):
            continue
        if _ASSIGN.match(line[1:]):
            continue
        if line.startswith("+") and line[1:].strip():
            plus += 1
        elif line.startswith("-") and line[1:].strip():
            minus += 1
    extra = [] if len(parts) <= limit else [f"... {len(parts) - limit} more constants"]
    lines = [f"+{plus}/-{minus} other lines"] if plus or minus else []
    return "; ".join(parts[:limit] + extra + lines) or "reformatted"


def _cell(m: Mapping[str, float] | None, key: str) -> str:
    v = (m or {}).get(key)
    return "n/a" if v is None else f"{float(v):.2f}" if key not in ("ITR",) else f"{float(v):.1f}"


def history_text(versions: Sequence[Individual], n: int, z: float = 1.0,
                 outcomes: Sequence[str] | None = None) -> str:
    """The lineage's versions as a markdown table: per round the metrics (SR with its standard
    error over ``n`` episodes), the quality ``SR-CR +- se``, the edit that made the version and
    what the search did with it (``outcomes[k]``, the keep rule's reason for version ``k``;
    None: the :func:`choose_base` reason with ``z``); a failed version shows its error instead
    of metrics."""
    head = ("| round | version | " + " | ".join(h for _, h in COLUMNS)
            + " | SR-CR +- se | edit | outcome |")
    rows = [head, "|" + "---|" * (len(COLUMNS) + 5)]
    for k, v in enumerate(versions):
        if measured(v):
            m = v.metrics or {}
            cells = [f"{_cell(m, 'SR')} +- {rate_se(m.get('SR') or 0.0, n):.2f}"]
            cells += [_cell(m, key) for key, _ in COLUMNS[1:]]
            q = f"{quality(m):.2f} +- {quality_se(m, n):.2f}"
        else:
            f = v.failure or {}
            cells = [f"failed: {f.get('kind', 'error')}: {str(f.get('message', ''))[:200]}"]
            cells += [""] * (len(COLUMNS) - 1)
            q = "n/a"
        if outcomes is not None:
            outcome = outcomes[k]
        else:
            outcome = choose_base(versions[: k + 1], n, z).reason
        edit = str(v.extra.get("edit") or ("initial version" if k == 0 else v.notes))[:240]
        rows.append(f"| {v.generation} | {v.id} | " + " | ".join(cells)
                    + f" | {q} | {edit} | {outcome} |")
    return "\n".join(rows)
