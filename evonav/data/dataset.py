"""The Stage I trajectory dataset: M scenarios x N_traj robot trajectories, stored compactly.

Humans ignore the robot, so the trajectories of a scenario share its human motion, with one
exception: a human that reaches its goal is respawned with CrowdNav++'s rejection test, which also
keeps clear of the robot, so after such a respawn near the robot the crowds of two trajectories can
differ. Human arrays are therefore stored once per scenario (for the longest trajectory) plus, for
each trajectory that diverges from it, only the tail from the first differing frame on. Robot
arrays are stored per trajectory. One ``.npz`` per setting (``random`` / ``no_random``) plus a
``meta.json``.

Bulky arrays are stored as float32 (positions to ~1e-6 m); the loader returns float64
:class:`~evonav.sim.record.EpisodeRecord` objects, from which
:func:`evonav.rewards.builtin.inst_traj_from_record` builds the exact ``inst``/``traj`` of
``docs/reward_interface.md``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from evonav.data.frames import ScenarioFrames, frames_from_episodes
from evonav.sim.record import OUTCOMES, EpisodeRecord

FORMAT_VERSION = 1
#: Per-frame human arrays of an EpisodeRecord that the dataset stores per scenario.
HUMAN_FIELDS = ("human_pos", "human_vel", "human_radius", "human_goal", "pred")


@dataclass
class Scenario:
    """One scenario: its seed and its trajectories (EpisodeRecords sharing the human motion)."""

    seed: int
    episodes: list[EpisodeRecord]
    behaviours: list[str]

    @property
    def num_frames(self) -> int:
        return max(e.num_steps for e in self.episodes)

    def frames(self) -> ScenarioFrames:
        e0 = self.episodes[0]
        return frames_from_episodes([e.robot_pos for e in self.episodes], e0.robot_goal,
                                    [e.outcome for e in self.episodes], e0.dt,
                                    records=self.episodes)


class TrajectoryDataset:
    """A list of scenarios of one setting, with save/load."""

    def __init__(self, setting: str, scenarios: Sequence[Scenario], meta: dict | None = None):
        self.setting = setting
        self.scenarios = list(scenarios)
        self.meta = dict(meta or {})

    # ------------------------------------------------------------------ access
    def __len__(self) -> int:
        return len(self.scenarios)

    def episodes(self) -> list[EpisodeRecord]:
        """All trajectories, scenario-major (scenario 0's trajectories first)."""
        return [e for s in self.scenarios for e in s.episodes]

    def group(self, flat: Sequence) -> list[list]:
        """Split a flat per-episode list (order of :meth:`episodes`) back into per-scenario lists."""
        out, k = [], 0
        for s in self.scenarios:
            out.append(list(flat[k:k + len(s.episodes)]))
            k += len(s.episodes)
        if k != len(flat):
            raise ValueError(f"expected {k} per-episode items, got {len(flat)}")
        return out

    def scenario_frames(self) -> list[ScenarioFrames]:
        return [s.frames() for s in self.scenarios]

    def num_frames(self) -> int:
        """Total reward calls needed to score one candidate (sum of trajectory lengths)."""
        return sum(e.num_steps for e in self.episodes())

    def outcome_counts(self) -> dict[str, int]:
        c = {o: 0 for o in OUTCOMES}
        for e in self.episodes():
            c[e.outcome] += 1
        return c

    def behaviour_counts(self) -> dict[str, int]:
        c: dict[str, int] = {}
        for s in self.scenarios:
            for b in s.behaviours:
                c[b] = c.get(b, 0) + 1
        return c

    def subset(self, m: int) -> "TrajectoryDataset":
        return TrajectoryDataset(self.setting, self.scenarios[:m], self.meta)

    # ------------------------------------------------------------------ storage
    def save(self, folder: str | Path) -> Path:
        """Write ``<folder>/<setting>.npz`` and ``<folder>/<setting>.meta.json``; return the npz path."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        arrays: dict[str, np.ndarray] = {}
        scen_rows, traj_rows = [], []
        for j, s in enumerate(self.scenarios):
            longest = max(s.episodes, key=lambda e: e.num_steps)
            F = longest.num_steps
            for name in HUMAN_FIELDS:
                arrays[f"s{j}_{name}"] = getattr(longest, name).astype(np.float32)
            scen_rows.append({"seed": s.seed, "frames": F})
            for i, (e, b) in enumerate(zip(s.episodes, s.behaviours)):
                T = e.num_steps
                div = T + 1  # first frame whose human state differs from the reference
                for name in HUMAN_FIELDS:
                    own = getattr(e, name).astype(np.float32)
                    ref = arrays[f"s{j}_{name}"][: T + 1]
                    diff = np.nonzero((own != ref).reshape(T + 1, -1).any(axis=1))[0]
                    if diff.size:
                        div = min(div, int(diff[0]))
                if div <= T:
                    for name in HUMAN_FIELDS:
                        arrays[f"s{j}_t{i}_{name}_tail"] = getattr(e, name)[div:].astype(np.float32)
                arrays[f"s{j}_t{i}_robot_pos"] = e.robot_pos
                arrays[f"s{j}_t{i}_robot_vel"] = e.robot_vel.astype(np.float32)
                arrays[f"s{j}_t{i}_visible"] = np.packbits(e.visible, axis=-1)
                arrays[f"s{j}_t{i}_rewards"] = e.rewards.astype(np.float32)
                traj_rows.append({"scenario": j, "index": i, "steps": T, "outcome": e.outcome,
                                  "behaviour": b, "policy": e.policy,
                                  "diverges_at": div if div <= T else None})
        e0 = self.scenarios[0].episodes[0]
        const = {k: getattr(e0, k) for k in ("dt", "robot_radius", "goal_threshold", "v_max",
                                            "sensing_range", "time_limit")}
        starts = np.array([s.episodes[0].robot_start for s in self.scenarios])
        goals = np.array([s.episodes[0].robot_goal for s in self.scenarios])
        arrays["robot_start"], arrays["robot_goal"] = starts, goals
        path = folder / f"{self.setting}.npz"
        tmp = folder / f"{self.setting}.tmp.npz"
        np.savez_compressed(tmp, **arrays)
        tmp.replace(path)
        meta = {"format": FORMAT_VERSION, "setting": self.setting, "constants": const,
                "num_humans": e0.num_humans, "scenarios": scen_rows, "trajectories": traj_rows,
                "info": self.meta}
        (folder / f"{self.setting}.meta.json").write_text(json.dumps(meta, indent=1))
        return path

    @classmethod
    def load(cls, folder: str | Path, setting: str) -> "TrajectoryDataset":
        folder = Path(folder)
        meta = json.loads((folder / f"{setting}.meta.json").read_text())
        if meta.get("format") != FORMAT_VERSION:
            raise ValueError(f"{folder}: dataset format {meta.get('format')} != {FORMAT_VERSION}")
        const = meta["constants"]
        H = int(meta["num_humans"])
        scenarios: list[Scenario] = []
        with np.load(folder / f"{setting}.npz") as z:
            starts, goals = z["robot_start"], z["robot_goal"]
            by_scen: dict[int, list[dict]] = {}
            for row in meta["trajectories"]:
                by_scen.setdefault(row["scenario"], []).append(row)
            for j, srow in enumerate(meta["scenarios"]):
                ref = {n: z[f"s{j}_{n}"].astype(np.float64) for n in HUMAN_FIELDS}
                eps, behs = [], []
                for row in by_scen.get(j, []):
                    i, T = row["index"], row["steps"]
                    div = row.get("diverges_at")
                    if div is None:
                        hum = {n: a[: T + 1] for n, a in ref.items()}
                    else:
                        hum = {n: np.concatenate([a[:div], z[f"s{j}_t{i}_{n}_tail"].astype(np.float64)])
                               for n, a in ref.items()}
                    vis = np.unpackbits(z[f"s{j}_t{i}_visible"], axis=-1, count=H).astype(bool)
                    eps.append(EpisodeRecord(
                        seed=int(srow["seed"]), setting=setting, **const,
                        robot_start=starts[j].copy(), robot_goal=goals[j].copy(),
                        robot_pos=z[f"s{j}_t{i}_robot_pos"],
                        robot_vel=z[f"s{j}_t{i}_robot_vel"].astype(np.float64),
                        human_pos=hum["human_pos"], human_vel=hum["human_vel"],
                        human_radius=hum["human_radius"], human_goal=hum["human_goal"],
                        visible=vis, pred=hum["pred"], truth_future=None,
                        rewards=z[f"s{j}_t{i}_rewards"].astype(np.float64),
                        outcome=row["outcome"], policy=row.get("policy", ""),
                        info={"behaviour": row["behaviour"]}))
                    behs.append(row["behaviour"])
                scenarios.append(Scenario(seed=int(srow["seed"]), episodes=eps, behaviours=behs))
        return cls(setting, scenarios, meta.get("info"))

    def __iter__(self) -> Iterator[Scenario]:
        return iter(self.scenarios)
