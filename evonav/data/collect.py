"""Collect the Stage I dataset: every scenario seed played by a mix of robot behaviours."""

from __future__ import annotations

import time
from typing import Any, Callable, Sequence

from evonav.data.behaviours import DEFAULT_MIX, make_behaviour
from evonav.data.dataset import Scenario, TrajectoryDataset
from evonav.sim.config import SimConfig
from evonav.sim.manifest import make_manifest
from evonav.sim.rollout import run_episodes


def behaviour_plan(n_traj: int, mix: Sequence[str] = DEFAULT_MIX) -> list[str]:
    """The behaviours of a scenario's ``n_traj`` trajectories: the mix in order, cycled."""
    if n_traj < 2:
        raise ValueError("a scenario needs at least 2 trajectories to rank")
    return [mix[i % len(mix)] for i in range(n_traj)]


def collect_dataset(setting: str, scenarios: int, trajectories: int, *,
                    sim: dict[str, Any] | None = None, mix: Sequence[str] = DEFAULT_MIX,
                    seed_start: int = 0, batch_size: int = 32,
                    log: Callable[[str], None] | None = None) -> TrajectoryDataset:
    """Play ``scenarios`` scenario seeds (the ``dataset`` manifest) with ``trajectories``
    behaviours each, in the given setting; humans ignore the robot, so the behaviours of one
    seed share the human motion.

    sim: extra SimConfig overrides (params.yaml ``sim``), applied on the setting's preset.
    The built-in CrowdNav++ reward is stored with each trajectory (for reference only).
    """
    cfg = SimConfig.from_dict({**(sim or {}), "setting": setting})
    seeds = make_manifest("dataset", scenarios, start=seed_start).seeds
    plan = behaviour_plan(trajectories, mix)
    per_behaviour: dict[str, list] = {}
    t0 = time.time()
    for name in dict.fromkeys(plan):
        per_behaviour[name] = run_episodes(make_behaviour(name), seeds, cfg, batch_size=batch_size)
        if log:
            log(f"{setting}: behaviour {name} done ({time.time() - t0:.1f}s)")
    scen = [Scenario(seed=int(s), episodes=[per_behaviour[name][j] for name in plan],
                     behaviours=list(plan))
            for j, s in enumerate(seeds)]
    meta = {"setting": setting, "scenarios": scenarios, "trajectories": trajectories,
            "mix": list(plan), "collect_seconds": round(time.time() - t0, 2),
            "sim": cfg.to_dict()}
    return TrajectoryDataset(setting, scen, meta)
