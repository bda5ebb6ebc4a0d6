"""Defaults shared by light modules (no torch import): the search's and the protocol's configs
read them without pulling in :mod:`evonav.rl.evaluate`."""

from __future__ import annotations

#: Default env slots stepped together by :func:`evonav.rl.evaluate.evaluate_model` (params
#: ``eval.batch_size``): all 100 episodes of a laptop evaluation at one H in one batch.
EVAL_BATCH_SIZE = 128
