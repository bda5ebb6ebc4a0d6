"""Per-frame state of a scenario's recorded trajectories: what Stage I's rules ranking reads.

:class:`ScenarioFrames` holds, for each trajectory of one scenario and each frame, the outcome
reached so far, the progress towards the goal, the elapsed time and the safety terms (intrusion
time into the humans' predicted positions, smallest gap so far). :func:`frames_from_episodes`
builds it from recorded episodes. It lives in ``data`` (the dataset builds it) and
:mod:`evonav.search.score1` ranks it, so the layers point one way (``data`` <- ``search``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np


@dataclass
class ScenarioFrames:
    """Per-frame state of one scenario's trajectories, frozen after each trajectory ends.

    All arrays have shape (N_traj, F) for frames 1..F.
    succeeded/collided: bool, outcome reached by that frame; progress: metres of distance-to-goal
    reduction since the start; time: seconds elapsed until the trajectory ended (or the frame);
    intrusion: seconds spent so far inside a human's predicted positions (0 when the dataset has
    no human arrays); min_gap: smallest robot-human surface gap so far, m (inf without humans).
    """

    succeeded: np.ndarray
    collided: np.ndarray
    progress: np.ndarray
    time: np.ndarray
    intrusion: np.ndarray | None = None
    min_gap: np.ndarray | None = None


def _safety_arrays(rec, dt: float, intrusion_dist: float) -> tuple[np.ndarray, np.ndarray]:
    """Per step 1..T: cumulative intrusion seconds and running minimum surface gap of one
    :class:`~evonav.sim.record.EpisodeRecord` (predictions of visible humans only)."""
    rp = np.asarray(rec.robot_pos, float)[1:]                      # (T, 2)
    hp = np.asarray(rec.human_pos, float)[1:]                      # (T, H, 2)
    T = rp.shape[0]
    if hp.ndim < 3 or hp.shape[1] == 0:
        return np.zeros(T), np.full(T, np.inf)
    rad = np.asarray(rec.human_radius, float)[1:]                  # (T, H)
    gap = np.linalg.norm(hp - rp[:, None, :], axis=-1) - float(rec.robot_radius) - rad
    pred = np.asarray(rec.pred, float)[1:]                         # (T, H, K, 2)
    vis = np.asarray(rec.visible, bool)[1:]                        # (T, H)
    if pred.size:
        d = np.linalg.norm(pred - rp[:, None, None, :], axis=-1).min(axis=-1)  # (T, H)
        d = np.where(vis, d, np.inf)
        intr = (d.min(axis=1) < intrusion_dist).astype(float)
    else:
        intr = np.zeros(T)
    return np.cumsum(intr) * dt, np.minimum.accumulate(gap.min(axis=1))


def frames_from_episodes(robot_pos: Sequence[np.ndarray], goal: np.ndarray, outcomes: Sequence[str],
                         dt: float, num_frames: int | None = None, records: Sequence | None = None,
                         intrusion_dist: float = 0.6) -> ScenarioFrames:
    """Build :class:`ScenarioFrames` for one scenario.

    robot_pos: per trajectory an array (T_i+1, 2) of positions (row 0 = start);
    outcomes: per trajectory "success" | "collision" | "timeout" (reached at its last step T_i);
    num_frames: F (default: max T_i); records: the trajectories' EpisodeRecords, for the
    intrusion and gap arrays (None: zeros / inf); intrusion_dist: centre distance to a predicted
    human position that counts as an intrusion (m; 0.6 as the ITR metric).
    """
    lengths = np.array([len(p) - 1 for p in robot_pos])
    F = int(num_frames or lengths.max())
    n = len(robot_pos)
    succeeded = np.zeros((n, F), bool)
    collided = np.zeros((n, F), bool)
    progress = np.zeros((n, F))
    time = np.zeros((n, F))
    intrusion = np.zeros((n, F))
    min_gap = np.full((n, F), np.inf)
    goal = np.asarray(goal, float)
    for i, (p, outc) in enumerate(zip(robot_pos, outcomes)):
        T = int(lengths[i])
        d = np.linalg.norm(np.asarray(p, float) - goal, axis=1)
        prog = d[0] - d[1:]  # frames 1..T
        idx = np.minimum(np.arange(F), T - 1)  # frozen after the end
        progress[i] = prog[idx]
        time[i] = (idx + 1) * dt
        if records is not None:
            intr, gap = _safety_arrays(records[i], dt, intrusion_dist)
            intrusion[i], min_gap[i] = intr[idx], gap[idx]
        if outc == "success":
            succeeded[i, T - 1:] = True
        elif outc == "collision":
            collided[i, T - 1:] = True
    return ScenarioFrames(succeeded, collided, progress, time, intrusion, min_gap)
