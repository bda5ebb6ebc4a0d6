"""A ranking with its uncertainty: each candidate's selection score ``q = SR - CR`` with its
standard error and interval, the paired gap to the next-ranked candidate, and, for a stage that
takes the top ``k`` of the previous stage's ranking, whether the cut between the ``k``-th and
the ``k+1``-th is beyond the noise.

Stage II writes this into its ``population.json`` (each ranking row's ``q``, ``q_se``,
``q_lo``, ``q_hi``, ``vs_next``; each candidate's ``extra["score"]``), Stage III reads it when it
selects its candidates (:func:`selection_report`, in its ``metrics.json`` as ``selection``) and
writes its own ranking the same way. Standard errors: :func:`evonav.search.paired.score_interval`
(evaluation noise over the episodes, training noise ``keep_seed_sd`` per training seed); gaps:
:func:`evonav.search.keep.compare` (paired over the shared episodes: every candidate of a stage
is evaluated on the same manifest and training seeds).
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

from evonav.search.keep import compare, scores_of
from evonav.search.lineage import measured, quality, quality_se
from evonav.search.population import Individual
from evonav.search.paired import score_interval


def selection_score(ind: Individual, n: int, n_seeds: int, seed_sd: float = 0.0
                    ) -> dict[str, Any]:
    """``{q, q_se, q_lo, q_hi, n, n_seeds, se_kind}`` of a measured candidate evaluated on ``n``
    episodes of ``n_seeds`` training seeds (its per-episode scores where stored)."""
    m = ind.metrics or {}
    return score_interval(quality(m), scores_of(ind), quality_se(m, n), n_seeds, seed_sd=seed_sd)


def ranking_rows(ranked: Sequence[Individual], metric_keys: Sequence[str], n: int, n_seeds: int,
                 seed_sd: float = 0.0) -> list[dict[str, Any]]:
    """The rows of a stage's ``population.json`` ranking, best first: rank, id, the metrics,
    the selection score with its uncertainty, and ``vs_next`` = ``{diff, se, paired}`` of the
    paired difference to the next measured candidate (None for the last or a failed one)."""
    rows = []
    for k, ind in enumerate(ranked):
        row: dict[str, Any] = {"rank": k + 1, "id": ind.id,
                               **{m: (ind.metrics or {}).get(m) for m in metric_keys}}
        if measured(ind):
            sc = ind.extra.get("score") or selection_score(ind, n, n_seeds, seed_sd)
            row.update({c: sc.get(c) for c in ("q", "q_se", "q_lo", "q_hi")})
            nxt = ranked[k + 1] if k + 1 < len(ranked) else None
            if nxt is not None and measured(nxt):
                d = compare(ind, nxt, n, n_seeds, seed_sd)
                row["vs_next"] = {"id": nxt.id, "diff": d.diff, "se": d.se, "paired": d.paired}
            else:
                row["vs_next"] = None
        rows.append(row)
    return rows


def selection_report(ranking: Sequence[Mapping[str, Any]], candidates: Sequence[Individual],
                     k: int, *, z: float = 2.0, n: int | None = None, n_seeds: int = 1,
                     seed_sd: float = 0.0) -> dict[str, Any]:
    """What a stage that takes the first ``k`` of a previous stage's ranking selects, with the
    uncertainty the previous stage measured.

    :param ranking: the previous stage's ``population.json`` ``ranking`` rows (best first).
    :param candidates: its ``candidates`` (Individuals with ``extra["score"]`` / ``["scores"]``).
    :param k: how many are taken.
    :param z: the margin, in standard errors, for the cut to count as beyond the noise.
    :returns: ``{"rows": [{rank, id, q, q_se, q_lo, q_hi, selected}] (the first k + 2),
        "cut": {last, first_out, diff, se, paired, beyond_noise} or None, "note"}``.
    """
    by_id = {c.id: c for c in candidates}
    rows = []
    for r in list(ranking)[: k + 2]:
        rows.append({"rank": r.get("rank"), "id": r.get("id"),
                     **{c: r.get(c) for c in ("q", "q_se", "q_lo", "q_hi")},
                     "selected": int(r.get("rank") or 0) <= k})
    cut = None
    if len(ranking) > k >= 1:
        last, out = ranking[k - 1], ranking[k]
        d = last.get("vs_next")
        if isinstance(d, Mapping) and d.get("id") == out.get("id") and d.get("se") is not None:
            diff, se, paired = float(d["diff"]), float(d["se"]), bool(d.get("paired"))
        else:  # an older ranking without gaps: compare the stored scores
            a, b = by_id.get(last.get("id")), by_id.get(out.get("id"))
            if a is None or b is None or not (measured(a) and measured(b)):
                diff = se = None
            else:
                ne = n or int((a.extra.get("score") or {}).get("n") or 1)
                g = compare(a, b, ne, n_seeds, seed_sd)
                diff, se, paired = g.diff, g.se, g.paired
        if diff is not None:
            cut = {"last": last.get("id"), "first_out": out.get("id"), "diff": diff, "se": se,
                   "paired": paired, "z": z, "beyond_noise": bool(diff > z * se)}
    if cut is None:
        note = "no candidate left out, or no scores to compare" if len(ranking) <= k else \
            "the cut could not be compared (no measured scores)"
    elif cut["beyond_noise"]:
        note = (f"the cut is beyond the noise: {cut['last']} leads {cut['first_out']} by "
                f"{cut['diff']:+.3f} +- {cut['se']:.3f}")
    else:
        note = (f"the cut is within the noise: {cut['last']} (taken) vs {cut['first_out']} "
                f"(left out) differ by {cut['diff']:+.3f} +- {cut['se']:.3f} in SR-CR")
    return {"rows": rows, "cut": cut, "note": note}


__all__ = ["selection_score", "ranking_rows", "selection_report"]
