"""The state a reward candidate sees: ``inst`` (a read-only mapping) and ``traj`` (robot path).

The simulator builds these objects every step (:mod:`evonav.sim.world_readout`) and the offline
Stage I dataset replays them, so their definition lives here, in the leaf layer.
:mod:`evonav.rewards.interface` re-exports it and turns it into the documentation and prompt
text (``docs/reward_interface.md``).

Timing convention: the reward for step ``t`` (the ``t``-th action, ``t >= 1``) is evaluated on the
state *after* that action was applied, i.e. ``traj[-1]`` is the robot position at time ``t * dt``
and ``inst["human_positions"]`` are the humans at the same time. ``traj`` therefore always holds at
least two positions (start and current).

Nothing in ``inst`` reveals the future beyond ``human_predictions``, which is what the policy's own
predictor (constant velocity by default) sees. Every array is a read-only NumPy view.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Mapping

import numpy as np


@dataclass(frozen=True)
class Field:
    """One entry of ``inst``: name, shape (symbolic), dtype, unit and meaning."""

    name: str
    shape: str
    dtype: str
    unit: str
    doc: str


#: Symbols used in shapes: H = number of humans (fixed per episode), t = current step index
#: (number of actions taken so far, t >= 1), K = prediction horizon (5 by default).
INST_FIELDS: tuple[Field, ...] = (
    Field("robot_start", "(2,)", "float64", "m", "Robot start position (x, y) of this episode."),
    Field("robot_goal", "(2,)", "float64", "m", "Robot goal position (x, y)."),
    Field("robot_radius", "()", "float", "m", "Robot disc radius r0 (0.3)."),
    Field("v_max", "()", "float", "m/s", "Robot maximum speed; actions are clipped to this norm."),
    Field("goal_threshold", "()", "float", "m",
          "Success when the robot centre is closer than this to the goal (0.3)."),
    Field("dt", "()", "float", "s", "Time step (0.25)."),
    Field("step", "()", "int", "-", "Current step index t (actions taken so far, >= 1)."),
    Field("time", "()", "float", "s", "Current time t * dt."),
    Field("time_limit", "()", "float", "s", "Episode time limit (50)."),
    Field("sensing_range", "()", "float", "m",
          "Robot sensing range, surface to surface (5). A human is visible iff "
          "||p_robot - p_h|| - r0 - r_h <= sensing_range."),
    Field("robot_velocity", "(2,)", "float64", "m/s", "Robot velocity (vx, vy) of the last action."),
    Field("human_positions", "(H, 2)", "float64", "m", "Current human positions (true)."),
    Field("human_velocities", "(H, 2)", "float64", "m/s", "Current human velocities (true)."),
    Field("human_radii", "(H,)", "float64", "m", "Current human radii."),
    Field("human_visible", "(H,)", "bool", "-", "Which humans are inside the sensing range now."),
    Field("human_trajectories", "(t+1, H, 2)", "float64", "m",
          "Human positions from time 0 to now (row -1 equals human_positions). A human that "
          "reached its goal and was replaced by a new one jumps to its new start."),
    Field("human_radii_history", "(t+1, H)", "float64", "m",
          "Human radii from time 0 to now (changes only when a human is replaced)."),
    Field("human_predictions", "(H, K, 2)", "float64", "m",
          "Predicted human positions 1..K steps ahead (k-th row = time (t+k) * dt), from the "
          "policy's predictor (constant velocity by default)."),
)

TRAJ_DOC = (
    "traj: float64 array of shape (t+1, 2), metres: the robot positions from time 0 (row 0 = "
    "robot_start) to now (row -1 = current position). Read-only."
)

FIELD_NAMES: tuple[str, ...] = tuple(f.name for f in INST_FIELDS)


def _ro_view(a: Any, dtype: Any = np.float64) -> np.ndarray:
    """A read-only view of ``a`` (``a`` itself when it already is read-only)."""
    arr = np.asarray(a, dtype=dtype)
    if arr.flags.writeable:
        arr = arr.view()
        arr.flags.writeable = False
    return arr


def _own(a: Any, dtype: Any = np.float64) -> np.ndarray:
    """A read-only copy of ``a`` that owns its memory (``base`` is None)."""
    arr = np.array(a, dtype=dtype, copy=True)
    arr.flags.writeable = False
    return arr


def make_inst(
    *,
    robot_start: np.ndarray,
    robot_goal: np.ndarray,
    robot_radius: float,
    v_max: float,
    goal_threshold: float,
    dt: float,
    step: int,
    time_limit: float,
    sensing_range: float,
    robot_velocity: np.ndarray,
    human_trajectories: np.ndarray,
    human_velocities: np.ndarray,
    human_radii_history: np.ndarray,
    human_visible: np.ndarray,
    human_predictions: np.ndarray,
    copy: bool = False,
) -> Mapping[str, Any]:
    """Build the read-only ``inst`` mapping for step ``step``.

    ``human_trajectories`` must be the history up to and including now, shape (step+1, H, 2);
    ``human_radii_history`` shape (step+1, H). By default views are taken, nothing is copied, and
    every array is marked read-only, so callers may pass slices of their own (writeable) buffers.
    With ``copy=True`` every array is a read-only copy instead (``human_positions`` /
    ``human_radii`` are rows of the copied histories): no array shares memory with the caller's.
    """
    _ro = _own if copy else _ro_view
    ht = _ro(human_trajectories)
    rh = _ro(human_radii_history)
    d = {
        "robot_start": _ro(robot_start),
        "robot_goal": _ro(robot_goal),
        "robot_radius": float(robot_radius),
        "v_max": float(v_max),
        "goal_threshold": float(goal_threshold),
        "dt": float(dt),
        "step": int(step),
        "time": float(step) * float(dt),
        "time_limit": float(time_limit),
        "sensing_range": float(sensing_range),
        "robot_velocity": _ro(robot_velocity),
        "human_positions": ht[-1],
        "human_velocities": _ro(human_velocities),
        "human_radii": rh[-1],
        "human_visible": _ro(human_visible, dtype=bool),
        "human_trajectories": ht,
        "human_radii_history": rh,
        "human_predictions": _ro(human_predictions),
    }
    return MappingProxyType(d)


def make_traj(robot_positions: np.ndarray, copy: bool = False) -> np.ndarray:
    """Read-only view (``copy=True``: read-only copy) of the robot positions up to now, shape
    (t+1, 2)."""
    return _own(robot_positions) if copy else _ro_view(robot_positions)
