"""Which cheap fidelity should Stage II use? The rule of issue 27, applied to measured numbers.

Each candidate fidelity comes with its measured cost (CPU-seconds per reward: its trainings for
all of its seeds plus its evaluation) and its Spearman rho with the ground truth (the Stage III
outcome at the final recipe) over a fixed reward set, with a bootstrap interval ``[lo, hi]``.

The rule (:func:`choose_fidelity`): the **cheapest** fidelity whose interval's lower bound is
above ``min_lo`` (0) and whose point estimate is at least ``min_rho`` (0.6) qualifies and is
chosen; ties in cost go to the higher rho, then to the name. If none qualifies, the best one
found is returned (highest rho, then the higher lower bound, then the cheaper), with
``qualifies = False`` and a reason that says so: the caller must report it as "none qualifies",
not as a default that met the bar.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable

#: The bar of issue 27: lower bound of the 95 % interval > 0, point estimate >= 0.6.
MIN_LO = 0.0
MIN_RHO = 0.6


@dataclass(frozen=True)
class FidelityScore:
    """One measured fidelity: ``cpu_s`` = CPU-seconds per reward (training of every seed +
    evaluation); ``rho`` = Spearman with the ground truth over ``n`` rewards; ``lo`` / ``hi`` =
    its bootstrap interval (NaN when undefined)."""

    name: str
    cpu_s: float
    rho: float
    lo: float
    hi: float
    n: int = 0


@dataclass(frozen=True)
class FidelityChoice:
    """The result of :func:`choose_fidelity`: ``name`` (None when nothing was measured),
    ``qualifies`` (whether it meets the bar), the names that meet it (cheapest first) and a
    one-line ``reason``."""

    name: str | None
    qualifies: bool
    qualifying: tuple[str, ...]
    reason: str


def _finite(x: float) -> bool:
    return x is not None and math.isfinite(float(x))


def qualifies(s: FidelityScore, *, min_rho: float = MIN_RHO, min_lo: float = MIN_LO) -> bool:
    """Whether ``s`` meets the bar: ``lo > min_lo`` and ``rho >= min_rho`` (both defined)."""
    return _finite(s.rho) and _finite(s.lo) and s.lo > min_lo and s.rho >= min_rho


def choose_fidelity(scores: Iterable[FidelityScore], *, min_rho: float = MIN_RHO,
                    min_lo: float = MIN_LO, min_n: int = 0) -> FidelityChoice:
    """The cheapest qualifying fidelity, or the best one found (see the module docstring).
    Fidelities measured on fewer than ``min_n`` rewards (an unfinished sweep) are not eligible;
    the reason counts them."""
    scores = [s for s in scores if _finite(s.cpu_s)]
    short = [s for s in scores if s.n < min_n]
    scores = [s for s in scores if s.n >= min_n]
    note = f" ({len(short)} with fewer than {min_n} rewards not eligible)" if short else ""
    ok = sorted((s for s in scores if qualifies(s, min_rho=min_rho, min_lo=min_lo)),
                key=lambda s: (s.cpu_s, -s.rho, s.name))
    bar = f"lower bound > {min_lo:g} and rho >= {min_rho:g}"
    if ok:
        c = ok[0]
        return FidelityChoice(c.name, True, tuple(s.name for s in ok),
                              f"{c.name}: the cheapest of {len(ok)} fidelities with {bar} "
                              f"(rho {c.rho:.2f} [{c.lo:.2f}, {c.hi:.2f}], {c.cpu_s:.0f} CPU-s "
                              f"per reward, n = {c.n}){note}")
    defined = [s for s in scores if _finite(s.rho)]
    if not defined:
        return FidelityChoice(None, False, (), f"no fidelity has a defined rho{note}")
    best = sorted(defined, key=lambda s: (-s.rho, -(s.lo if _finite(s.lo) else -math.inf),
                                          s.cpu_s, s.name))[0]
    lo = f"{best.lo:.2f}" if _finite(best.lo) else "n/a"
    return FidelityChoice(best.name, False, (),
                          f"none qualifies ({bar}); best found: {best.name} (rho "
                          f"{best.rho:.2f}, lower bound {lo}, {best.cpu_s:.0f} CPU-s per reward, "
                          f"n = {best.n}){note}")


__all__ = ["MIN_LO", "MIN_RHO", "FidelityScore", "FidelityChoice", "qualifies", "choose_fidelity"]
