"""Errors a stage raises when its inputs or results cannot go on (not a bug in evonav).

The CLI (``evonav stage``) prints such an error as one clear message and exits with status 1,
without a Python traceback; the stage's ``run.json`` and ``log.txt`` keep the details and every
finished result stays in its folder. Any other exception is a bug and keeps its traceback.
"""

from __future__ import annotations


class StageError(RuntimeError):
    """A stage stopped for a reason its message states (e.g. too few valid candidates)."""


class NoValidRewardError(StageError):
    """A reward search ended without a valid reward, or a stage needs the winner of a search
    that found none (the message says which, with the answers tried and where to look)."""


__all__ = ["StageError", "NoValidRewardError"]
