"""Which version of a refinement lineage (Stages II/III) survives an edit: the keep rule.

Params ``<stage>.keep_rule``:

* ``paired_se`` (default): an edit is kept only when it beats its parent beyond the noise of the
  stage's fidelity. Parent and child are evaluated on the same episodes (the stage's seed
  manifest for the same training seeds), so the comparison is paired episode by episode
  (:func:`evonav.search.paired.paired_diff`): the child is kept when the paired mean difference
  of the selection score exceeds ``keep_z`` standard errors, ``dbar > keep_z * se`` (one-sided;
  ``keep_z`` 2 is a one-sided test at about 2.3 %, 1.645 at 5 %), where ``se`` includes the
  training noise ``keep_seed_sd`` of the fidelity. Otherwise the lineage keeps its parent: the
  next edit starts from the parent again, and the rejected version is not ranked
  (:func:`ranking_pool`).
* ``revert_z`` (the rule before, for comparison): the next edit starts from the latest version
  unless it is worse than the lineage's best by more than ``revert_z`` standard errors of the
  unpaired difference (:func:`evonav.search.lineage.choose_base`); every version is ranked.

Every measured version gets a :class:`KeepRecord` (``extra["keep"]``, ``history.csv``): the rule,
the version it was compared with, the difference and its standard error, the decision and why.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Sequence

from evonav.search.lineage import Decision, best_version, choose_base, measured, quality, quality_se
from evonav.search.paired import EpisodeScores, PairedDiff, paired_diff, unpaired_diff
from evonav.search.population import Individual

#: The keep rules (params ``<stage>.keep_rule``).
KEEP_RULES = ("paired_se", "revert_z")


@dataclass(frozen=True)
class KeepRule:
    """rule: one of :data:`KEEP_RULES`; keep_z: the margin of ``paired_se`` in standard errors;
    seed_sd: the standard deviation of q across training seeds at the stage's fidelity (the
    training noise, :mod:`evonav.search.paired`); revert_z: the margin of ``revert_z``."""

    rule: str = "paired_se"
    keep_z: float = 2.0
    seed_sd: float = 0.0
    revert_z: float = 1.0

    def __post_init__(self) -> None:
        if self.rule not in KEEP_RULES:
            raise ValueError(f"keep_rule must be one of {KEEP_RULES}, got {self.rule!r}")
        if not (math.isfinite(self.keep_z) and self.keep_z >= 0):
            raise ValueError(f"keep_z must be a finite number >= 0, got {self.keep_z!r}")
        if not (math.isfinite(self.seed_sd) and self.seed_sd >= 0):
            raise ValueError(f"keep_seed_sd must be a finite number >= 0, got {self.seed_sd!r}")


@dataclass(frozen=True)
class KeepRecord:
    """The decision on one version: ``kept`` (it becomes the lineage's current version) or not;
    ``against``: the version it was compared with (its parent for ``paired_se``, the lineage's
    best for ``revert_z``); ``diff``/``se``/``margin``: the difference of the selection score
    (version minus ``against``), its standard error and the threshold it had to pass."""

    version: str
    rule: str
    kept: bool
    decision: str
    reason: str
    against: str | None = None
    diff: float | None = None
    se: float | None = None
    margin: float | None = None
    n_pairs: int | None = None
    paired: bool | None = None
    test: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def scores_of(ind: Individual) -> EpisodeScores | None:
    """The per-episode selection scores the evaluation stored (``extra["scores"]``), if any."""
    d = ind.extra.get("scores")
    return EpisodeScores.from_dict(d) if isinstance(d, dict) and d.get("score") else None


def compare(a: Individual, b: Individual, n: int, n_seeds: int, seed_sd: float = 0.0
            ) -> PairedDiff:
    """``a - b`` of the selection score: paired over their shared episodes when both have
    per-episode scores, else unpaired from their metrics over ``n`` episodes."""
    sa, sb = scores_of(a), scores_of(b)
    if sa is not None and sb is not None and len(set(sa.scores) & set(sb.scores)) >= 2:
        return paired_diff(sa, sb, seed_sd=seed_sd)
    ma, mb = a.metrics or {}, b.metrics or {}
    return unpaired_diff(quality(ma), quality_se(ma, n), quality(mb), quality_se(mb, n), n,
                         n_seeds, seed_sd=seed_sd)


def judge(child: Individual, parent: Individual, rule: KeepRule, n: int, n_seeds: int
          ) -> KeepRecord:
    """The ``paired_se`` decision on ``child``, an edit of ``parent``."""
    base = dict(version=child.id, rule="paired_se", against=parent.id)
    if not measured(child):
        return KeepRecord(kept=False, decision="parent kept",
                          reason=f"{child.id} failed; the lineage keeps {parent.id}", **base)
    if not measured(parent):
        return KeepRecord(kept=True, decision="kept",
                          reason=f"{parent.id} failed, {child.id} was measured: kept", **base)
    if child.digest == parent.digest:
        return KeepRecord(kept=False, decision="parent kept",
                          reason=f"{child.id} has the code of {parent.id} (no edit): "
                                 f"the lineage keeps {parent.id}", **base)
    d = compare(child, parent, n, n_seeds, rule.seed_sd)
    margin = rule.keep_z * d.se
    kept = d.diff > margin
    how = "paired" if d.paired else "unpaired"
    verdict = "kept" if kept else f"not beyond the noise: the lineage keeps {parent.id}"
    return KeepRecord(kept=kept, decision="kept" if kept else "parent kept",
                      reason=(f"{child.id} vs {parent.id}: SR-CR {d.diff:+.3f} +- {d.se:.3f} "
                              f"({how}, {d.n_pairs} episodes, {d.n_seeds} seed(s)), needs > "
                              f"{rule.keep_z:g} x se = {margin:.3f}: {verdict}"),
                      diff=d.diff, se=d.se, margin=margin, n_pairs=d.n_pairs, paired=d.paired,
                      test=d.to_dict(), **base)


def _parent(v: Individual, earlier: Sequence[Individual], current: Individual) -> Individual:
    """The version ``v`` was edited from (``extra["base"]``), else the lineage's current one."""
    pid = (v.extra.get("base") or {}).get("id")
    return next((e for e in earlier if e.id == pid), current)


def walk(versions: Sequence[Individual], rule: KeepRule, n: int, n_seeds: int
         ) -> tuple[Individual, list[KeepRecord]]:
    """The lineage's current version after its last version, and one record per version."""
    first = versions[0]
    records = [KeepRecord(version=first.id, rule=rule.rule, kept=True, decision="initial",
                          reason="initial version")]
    if rule.rule == "revert_z":
        for j in range(1, len(versions)):
            dec = choose_base(versions[: j + 1], n, rule.revert_z)
            records.append(_revert_record(versions[: j + 1], dec, rule, n, n_seeds))
        return choose_base(versions, n, rule.revert_z).base, records
    current = first
    for j in range(1, len(versions)):
        v = versions[j]
        rec = judge(v, _parent(v, versions[:j], current), rule, n, n_seeds)
        records.append(rec)
        if rec.kept:
            current = v
    return current, records


def _revert_record(versions: Sequence[Individual], dec: Decision, rule: KeepRule, n: int,
                   n_seeds: int) -> KeepRecord:
    latest, best = versions[-1], best_version(versions)
    base = dict(version=latest.id, rule="revert_z", kept=not dec.reverted,
                decision="reverted" if dec.reverted else "kept", reason=dec.reason)
    if best is None or best is latest or not measured(latest):
        return KeepRecord(against=None if best is None else best.id, **base)
    d = compare(latest, best, n, n_seeds)
    return KeepRecord(against=best.id, diff=d.diff, se=d.se, margin=-rule.revert_z * d.se,
                      n_pairs=d.n_pairs, paired=d.paired, test=d.to_dict(), **base)


def next_base(versions: Sequence[Individual], rule: KeepRule, n: int, n_seeds: int) -> Decision:
    """The version the lineage's next edit starts from; ``reverted`` when it is not the latest."""
    current, records = walk(versions, rule, n, n_seeds)
    return Decision(current, current is not versions[-1], records[-1].reason)


def ranking_pool(lineages: Sequence[Sequence[Individual]], all_versions: Sequence[Individual],
                 rule: KeepRule, n: int, n_seeds: int) -> list[Individual]:
    """The versions the final ranking chooses from: every measured version (one per code) for
    ``revert_z``; each lineage's current version for ``paired_se`` (an edit that did not beat
    its parent beyond the noise was not kept), one per code."""
    if rule.rule == "revert_z":
        return list(all_versions)
    seen: set[str] = set()
    out = []
    for versions in lineages:
        cur = walk(versions, rule, n, n_seeds)[0]
        if cur.digest not in seen:
            seen.add(cur.digest)
            out.append(cur)
    return out


__all__ = ["KEEP_RULES", "KeepRule", "KeepRecord", "scores_of", "compare", "judge", "walk",
           "next_base", "ranking_pool"]
