"""Stage ``card_trainall``: CARD once more with ``card.skip_training_on_tpe_fail: false`` (the
released code's reading: a reward that fails Trajectory Preference Evaluation is trained anyway),
everything else as the ``card`` stage. It exists for the cost table (CARD in both skip settings);
its winner does not feed the main table. Outputs in ``out/card_trainall/<setting>/``, the same
files as ``card`` (``costs.csv``, ``llm_calls.csv``, ``history.csv``, ``best/``, ``metrics.json``).
"""

from __future__ import annotations

import os
from typing import Any

from evonav.stages import card


def run(params: dict[str, Any], outdir: str | os.PathLike, setting: str | None = None
        ) -> dict[str, Any]:
    return card.run(params, outdir, setting, skip_training_on_tpe_fail=False)
