"""The Ray driver of tests/test_ray_cluster.py, run as its own process:
``python tests/ray_driver.py SPEC.json`` trains one Stage III round as the pipeline does
(:func:`evonav.search.refine_rl.default_train` with the config of ``spec["params"]``, whose
``stage3.backend`` / ``stage3.ray_address`` send it to the cluster through
``run_trainings(backend="ray")``) and writes ``{task_id: TrainResult dict}`` to
``spec["out"]``. A process of its own keeps Ray's per-process state (the connection, its auth
token) out of the test process."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any, Mapping


def train_round(params: Mapping[str, Any], population: list[dict[str, Any]], round_dir: Path,
                checkpoint_dir: Path) -> dict[str, Any]:
    """``{task_id: TrainResult}`` of one Stage III round of ``population`` (Individual fields)."""
    from evonav.search.population import Individual
    from evonav.search.refine_rl import default_train
    from evonav.search.stage3 import config_from_params

    cfg = config_from_params(params)
    pop = [Individual(**d) for d in population]
    out = default_train(cfg, pop, round_dir, checkpoint_dir)
    return {f"{i.id}-seed{s}": r for i in pop for s, r in zip(cfg.train_seeds, out[i.id])}


def main(spec_file: str) -> None:
    from evonav.runrecord import write_json

    with open(spec_file) as f:
        spec = json.load(f)
    res = train_round(spec["params"], spec["population"], Path(spec["round_dir"]),
                      Path(spec["checkpoint_dir"]))
    write_json(spec["out"], {k: r.to_dict() for k, r in res.items()})


if __name__ == "__main__":
    main(sys.argv[1])
