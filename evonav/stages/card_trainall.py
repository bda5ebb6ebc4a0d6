"""Stage ``card_trainall``: CARD once more with ``card.skip_training_on_tpe_fail: false`` (the
released code's reading: a reward that fails Trajectory Preference Evaluation is trained anyway),
everything else as the ``card`` stage. It exists for the cost table (CARD in both skip settings);
its winner does not feed the main table. Outputs in ``out/card_trainall/<setting>/``, the same
files as ``card`` (``costs.csv``, ``llm_calls.csv``, ``history.csv``, ``best/``, ``metrics.json``).

The override is written into the params the CARD stage code receives, so its fingerprint,
``run.json`` (which names the stage ``card``: the code is the card stage's) and ``metrics.json``
(``skip_training_on_tpe_fail: false``) record it. The card stage's files are not edited, so the
existing ``card`` stage's DVC dependencies stay as they were.
"""

from __future__ import annotations

import os
from typing import Any

from evonav.stages import card

OVERRIDE = {"skip_training_on_tpe_fail": False}


def trainall_params(params: dict[str, Any]) -> dict[str, Any]:
    """``params`` with the one override on the ``card`` group."""
    return {**params, "card": {**params["card"], **OVERRIDE}}


def run(params: dict[str, Any], outdir: str | os.PathLike, setting: str | None = None
        ) -> dict[str, Any]:
    return card.run(trainall_params(params), outdir, setting)
