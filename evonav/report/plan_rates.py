"""The per-unit rates behind ``evonav plan``'s hour estimates (``plan_rates.csv``).

Every rate in the file is one row: ``rate`` (what it measures), ``algo`` / ``policy`` /
``human_num`` (what it applies to; ``*`` = any), ``value`` and ``unit``, ``kind`` (``measured``
on this repository's machines, ``derived`` from measured numbers by a stated ratio, or
``assumed``) and ``source`` (the committed file the number comes from). Nothing here is measured
at run time. Units:

* ``train_cpu``: env-steps per CPU-second of one training process (1 torch thread, on the CPU);
* ``train_gpu``: env-steps per second of one training on a GPU (wall = GPU occupancy; 0 = use
  the CPU rate of the same recipe);
* ``eval_cpu``: CPU-seconds per evaluation episode of a trained policy (batched, 1 thread);
* ``stage1_cpu``: CPU-seconds per Stage I scoring of one candidate on one trajectory;
* ``collect_cpu``: CPU-seconds per collected trajectory; ``classical_cpu``: per classical
  (ORCA / Social Force) episode;
* ``stage_cpu`` / ``stage_wall``: CPU-seconds / wall seconds of one stage run with no work
  (imports, worker start);
* ``llm_call``: wall seconds per proposer call (``policy`` column = the proposer kind).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

RATES_FILE = Path(__file__).with_name("plan_rates.csv")


@dataclass(frozen=True)
class Rate:
    """One row of the rates file (see the module docstring for the units)."""

    rate: str
    algo: str
    policy: str
    human_num: str
    value: float
    unit: str
    kind: str
    source: str

    def key(self) -> str:
        """Short name, e.g. ``train_cpu ppo_laptop/crowdnav_laptop H=5``."""
        parts = [p for p in (self.algo, self.policy) if p != "*"]
        h = f" H={self.human_num}" if self.human_num != "*" else ""
        return f"{self.rate} {'/'.join(parts)}{h}".strip()


class Rates:
    """The rates file, with lookups that say which row (or rows) they used.

    Every lookup returns ``(value, rows used)``; ``value`` is NaN when no row applies (the plan
    then prints ``?`` and names what is missing)."""

    def __init__(self, rows: list[Rate]) -> None:
        self.rows = rows
        self.used: dict[str, Rate] = {}
        self.missing: set[str] = set()

    @classmethod
    def load(cls, path: str | Path = RATES_FILE) -> "Rates":
        """Read ``path`` (default: the committed ``plan_rates.csv``)."""
        with open(path, newline="") as f:
            rows = [Rate(r["rate"], r["algo"], r["policy"], r["human_num"], float(r["value"]),
                         r["unit"], r["kind"], r["source"]) for r in csv.DictReader(f)]
        return cls(rows)

    def _pick(self, rate: str, algo: str = "*", policy: str = "*") -> list[Rate]:
        return [r for r in self.rows if r.rate == rate and r.algo in (algo, "*")
                and r.policy in (policy, "*")]

    def _use(self, rows: list[Rate]) -> None:
        for r in rows:
            self.used[r.key()] = r

    def scalar(self, rate: str, policy: str = "*") -> float:
        """A rate with no recipe (``stage1_cpu``, ``eval_cpu`` of ``policy``, ...)."""
        rows = self._pick(rate, policy=policy)
        if not rows:
            self.missing.add(f"{rate} {policy}")
            return math.nan
        self._use(rows[:1])
        return rows[0].value

    def train_cpu(self, algo: str, policy: str, human_num: int, candidate: bool = False) -> float:
        """env-steps per CPU-second of a training of ``policy`` with ``algo`` at ``human_num``
        humans: the row at that H, else linear in H between the nearest rows below and above,
        else the nearest row; no row of this algo: the policy's rows of another algo.
        ``candidate``: the reward is a candidate's code; its ``train_cpu_candidate`` rows of this
        algo and policy when there are any, else the ``train_cpu`` rows (measured with the
        built-in reward, or, for the A2C proxy, with the candidates themselves)."""
        if candidate:
            rows = [r for r in self._pick("train_cpu_candidate", algo, policy)
                    if r.algo == algo and r.policy == policy]
            if rows:
                return self._by_h(rows, human_num)
        rows = [r for r in self._pick("train_cpu", algo, policy) if r.algo == algo] \
            or [r for r in self._pick("train_cpu", policy=policy) if r.policy == policy]
        if not rows:
            self.missing.add(f"train_cpu {algo}/{policy}")
            return math.nan
        return self._by_h(rows, human_num)

    def _by_h(self, rows: list[Rate], human_num: int) -> float:
        """The rate at ``human_num`` from rows of one recipe (see :meth:`train_cpu`)."""
        by_h = sorted(((int(r.human_num), r) for r in rows), key=lambda t: t[0])
        exact = [r for h, r in by_h if h == human_num]
        if exact:
            self._use(exact[:1])
            return exact[0].value
        lo = [(h, r) for h, r in by_h if h < human_num]
        hi = [(h, r) for h, r in by_h if h > human_num]
        if lo and hi:
            (h0, r0), (h1, r1) = lo[-1], hi[0]
            self._use([r0, r1])
            return r0.value + (r1.value - r0.value) * (human_num - h0) / (h1 - h0)
        h, r = (lo[-1] if lo else hi[0])
        self._use([r])
        return r.value

    def train_gpu(self, algo: str, policy: str, human_num: int) -> float:
        """env-steps per second of a training on a GPU (the CPU rate where the file says 0)."""
        rows = [r for r in self._pick("train_gpu", policy=policy) if r.policy == policy]
        if not rows:
            self.missing.add(f"train_gpu {policy}")
            return math.nan
        self._use(rows[:1])
        return rows[0].value if rows[0].value > 0 else self.train_cpu(algo, policy, human_num)

    def used_rows(self) -> list[dict[str, Any]]:
        """The rows the estimates used, sorted by name (for the printed notes and ``--json``)."""
        return [{"rate": k, "value": r.value, "unit": r.unit, "kind": r.kind, "source": r.source}
                for k, r in sorted(self.used.items())]


__all__ = ["RATES_FILE", "Rate", "Rates"]
