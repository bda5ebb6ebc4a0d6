"""Seed manifests: fixed, named lists of distinct scenario seeds, one list per purpose.

A scenario seed fully determines one episode's scenario (robot start/goal, humans, and their
random goal changes). Every purpose draws from its own block of the integer line, so the sets are
disjoint by construction, and all of them are disjoint from the training seeds
(``seed >= TRAIN_SEED_BASE``)::

    purpose   block
    test      [100_000, 200_000)      the evaluation test set (paper tables)
    val       [200_000, 300_000)      validation / model selection
    stage2    [300_000, 400_000)      Stage II short proxy evaluations
    stage3    [400_000, 500_000)      Stage III candidate evaluations
    dataset   [500_000, 600_000)      Stage I pre-collected trajectory scenarios
    render    [600_000, 700_000)      pictures / animations
    train     [10_000_000, 2**31)     training environments (see :func:`train_seed`)

``make_manifest("test", 500)`` is the first 500 seeds of the ``test`` block; it is the same on
every machine, and a stored manifest (:meth:`SeedManifest.save`) can be checked against it.

CrowdNav++ test seeds are available as :func:`crowdnav_seeds` for readers who want to replay
its evaluation: ``1000 + 425 + (2 i mod 500)``, which holds only 250 distinct scenarios in its
500 test episodes (each episode burns one extra seed on the auto-reset, and the test counter wraps
at 500). Our manifests do not reproduce that.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

#: Width of each purpose's seed block.
BLOCK_SIZE = 100_000

#: First seed of each purpose's block.
PURPOSE_BASE: dict[str, int] = {
    "test": 100_000,
    "val": 200_000,
    "stage2": 300_000,
    "stage3": 400_000,
    "dataset": 500_000,
    "render": 600_000,
}

#: Training environments use seeds from here upwards (never in any evaluation block).
TRAIN_SEED_BASE = 10_000_000
#: Exclusive upper bound for every seed (fits numpy's legacy and SeedSequence seeding).
SEED_MAX = 2**31

#: CrowdNav++ constants (rl/evaluation.py, crowd_sim_var_num.py): test offset, arguments.seed,
#: test case_size; the counter advances by 2 per evaluated episode.
CROWDNAV_TEST_OFFSET = 1000
CROWDNAV_SEED = 425
CROWDNAV_TEST_SIZE = 500


@dataclass(frozen=True)
class SeedManifest:
    """A named, ordered list of scenario seeds.

    Attributes:
        purpose: one of :data:`PURPOSE_BASE`, ``"crowdnav"`` or ``"custom"``.
        seeds: the seeds in evaluation order (ints in ``[0, SEED_MAX)``).
        allow_duplicates: only True for the CrowdNav++ replay list; every other manifest is
            checked to hold distinct seeds.
        note: free text (where it came from).
    """

    purpose: str
    seeds: tuple[int, ...]
    allow_duplicates: bool = False
    note: str = ""
    meta: dict = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        seeds = tuple(_as_seed(s) for s in self.seeds)
        object.__setattr__(self, "seeds", seeds)
        if not self.allow_duplicates:
            check_distinct(seeds)

    def __len__(self) -> int:
        return len(self.seeds)

    def __iter__(self):
        return iter(self.seeds)

    def to_dict(self) -> dict:
        return {"purpose": self.purpose, "seeds": list(self.seeds),
                "allow_duplicates": self.allow_duplicates, "note": self.note, "meta": self.meta}

    def save(self, path: str | os.PathLike) -> Path:
        """Write the manifest as JSON (atomically) and return the path."""
        from evonav.runrecord import write_json

        path = Path(path)
        write_json(path, self.to_dict())
        return path

    @classmethod
    def load(cls, path: str | os.PathLike, *, verify: bool = True) -> "SeedManifest":
        """Read a manifest written by :meth:`save`.

        With ``verify`` (default), a manifest whose purpose is a standard block must equal
        :func:`make_manifest` for its length (so an edited or stale file is caught).
        """
        with open(path) as f:
            d = json.load(f)
        if not isinstance(d, dict) or "seeds" not in d or "purpose" not in d:
            raise ValueError(f"{path}: not a seed manifest (needs 'purpose' and 'seeds')")
        m = cls(purpose=str(d["purpose"]), seeds=tuple(d["seeds"]),
                allow_duplicates=bool(d.get("allow_duplicates", False)),
                note=str(d.get("note", "")), meta=dict(d.get("meta", {})))
        if verify and m.purpose in PURPOSE_BASE:
            expected = make_manifest(m.purpose, len(m.seeds))
            if expected.seeds != m.seeds:
                raise ValueError(f"{path}: seeds differ from make_manifest({m.purpose!r}, "
                                 f"{len(m.seeds)}); regenerate it or load with verify=False")
        return m


def _as_seed(s: object) -> int:
    if isinstance(s, bool) or not isinstance(s, (int,)) and not hasattr(s, "__index__"):
        raise TypeError(f"seed must be an int, got {type(s).__name__}: {s!r}")
    v = int(s)  # numpy integers have __index__
    if not 0 <= v < SEED_MAX:
        raise ValueError(f"seed {v} outside [0, {SEED_MAX})")
    return v


def check_distinct(seeds: Iterable[int]) -> None:
    """Raise ValueError naming the repeated seeds if ``seeds`` holds any seed twice."""
    seen: set[int] = set()
    dup: list[int] = []
    for s in seeds:
        if s in seen:
            dup.append(s)
        seen.add(s)
    if dup:
        head = ", ".join(map(str, sorted(set(dup))[:10]))
        raise ValueError(f"seed list is not distinct: {len(dup)} repeats (e.g. {head})")


def check_disjoint(*manifests: SeedManifest | Sequence[int]) -> None:
    """Raise ValueError if any two of the given seed lists share a seed."""
    owner: dict[int, int] = {}
    for i, m in enumerate(manifests):
        for s in set(m):
            if s in owner and owner[s] != i:
                raise ValueError(f"seed {s} appears in seed lists #{owner[s]} and #{i}")
            owner[s] = i


def make_manifest(purpose: str, n: int, *, start: int = 0) -> SeedManifest:
    """The standard manifest: seeds ``PURPOSE_BASE[purpose] + start + i`` for ``i < n``.

    Args:
        purpose: a key of :data:`PURPOSE_BASE`.
        n: number of seeds (episodes), ``0 < start + n <= BLOCK_SIZE``.
        start: skip the first ``start`` seeds of the block (e.g. a second, fresh chunk).
    """
    if purpose not in PURPOSE_BASE:
        raise ValueError(f"unknown purpose {purpose!r}; choose one of {', '.join(PURPOSE_BASE)}")
    n, start = int(n), int(start)
    if n <= 0 or start < 0 or start + n > BLOCK_SIZE:
        raise ValueError(f"need 0 < n and 0 <= start with start + n <= {BLOCK_SIZE}; "
                         f"got n={n}, start={start}")
    base = PURPOSE_BASE[purpose] + start
    return SeedManifest(purpose=purpose, seeds=tuple(range(base, base + n)),
                        note=f"make_manifest({purpose!r}, {n}, start={start})")


def train_seed(i: int) -> int:
    """The i-th training seed (``TRAIN_SEED_BASE + i``): never in an evaluation block."""
    i = int(i)
    if i < 0 or TRAIN_SEED_BASE + i >= SEED_MAX:
        raise ValueError(f"training seed index {i} out of range")
    return TRAIN_SEED_BASE + i


def is_eval_seed(seed: int) -> bool:
    """True if ``seed`` lies in any evaluation/dataset block (so training must not use it)."""
    return any(b <= seed < b + BLOCK_SIZE for b in PURPOSE_BASE.values())


def crowdnav_seeds(n: int = CROWDNAV_TEST_SIZE, *, seed: int = CROWDNAV_SEED) -> list[int]:
    """CrowdNav++'s test-episode seeds: ``1000 + seed + (2 i mod 500)`` for ``i < n``.

    With the default 500 episodes only 250 are distinct (episode 250 replays episode 0). The
    seeds only mean the same scenarios as in CrowdNav++ if the scenario generator consumes
    numpy's legacy global RNG exactly as CrowdNav++ does; ours does not promise that, so this is
    a reproduction of the *sequence*, for readers comparing episode bookkeeping.
    """
    n = int(n)
    if n <= 0:
        raise ValueError(f"n must be positive, got {n}")
    return [CROWDNAV_TEST_OFFSET + seed + (2 * i) % CROWDNAV_TEST_SIZE for i in range(n)]


def crowdnav_reset_seeds(n: int = CROWDNAV_TEST_SIZE, *, seed: int = CROWDNAV_SEED) -> list[int]:
    """The seed of the scenario CrowdNav++'s auto-reset builds after test episode ``i``
    (``1000 + seed + ((2 i + 1) mod 500)``): its robot start is where CrowdNav++'s path length
    jumps to at the end of episode ``i``."""
    n = int(n)
    if n <= 0:
        raise ValueError(f"n must be positive, got {n}")
    return [CROWDNAV_TEST_OFFSET + seed + (2 * i + 1) % CROWDNAV_TEST_SIZE for i in range(n)]


def crowdnav_manifest(n: int = CROWDNAV_TEST_SIZE) -> SeedManifest:
    """:func:`crowdnav_seeds` as a manifest (duplicates allowed, marked in the note)."""
    seeds = crowdnav_seeds(n)
    return SeedManifest(purpose="crowdnav", seeds=tuple(seeds), allow_duplicates=True,
                        note=f"CrowdNav++ test seed sequence, {len(set(seeds))} distinct of {n}")
