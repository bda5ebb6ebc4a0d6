"""One finished episode as plain arrays: what metrics, rendering, the Stage I dataset and the
reward-equivalence tests consume. The simulator fills it; nothing here depends on the simulator.

Shapes: T = number of steps taken (actions), H = humans, K = prediction horizon.
Index 0 is the state at reset; index t the state after the t-th action.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

OUTCOMES = ("success", "collision", "timeout")

#: Outcome codes of :attr:`evonav.sim.world.World.outcome` and their names (those of OUTCOMES).
RUNNING, SUCCESS, COLLISION, TIMEOUT = 0, 1, 2, 3
OUTCOME_NAMES = {SUCCESS: "success", COLLISION: "collision", TIMEOUT: "timeout"}


@dataclass
class EpisodeRecord:
    """A finished (or, for datasets, truncated) episode.

    Attributes (units: metres, seconds, m/s):
        seed: scenario seed that generated the episode.
        setting: "random" or "no_random".
        dt: time step.
        robot_radius, goal_threshold, v_max, sensing_range, time_limit: robot/episode constants.
        robot_start, robot_goal: (2,).
        robot_pos: (T+1, 2) robot positions.
        robot_vel: (T+1, 2) robot velocities (row 0 = zeros).
        human_pos: (T+1, H, 2) true human positions.
        human_vel: (T+1, H, 2) true human velocities.
        human_radius: (T+1, H) human radii (change only when a human is replaced).
        human_goal: (T+1, H, 2) human goals.
        visible: (T+1, H) bool, sensed by the robot.
        pred: (T+1, H, K, 2) the policy's predicted positions 1..K steps ahead.
        truth_future: (T+1, H, K, 2) the humans' true future positions 1..K steps ahead (ORCA
            rollout of the humans' own policies from that state; used for test-phase ITR / SD).
            May be None when the episode was run without truth predictions.
        rewards: (T+1,) per-step reward given by the env (row 0 = 0).
        outcome: one of OUTCOMES (the env's termination reason at the last step).
        policy: name of the robot policy that produced it.
        info: free-form extras.
    """

    seed: int
    setting: str
    dt: float
    robot_radius: float
    goal_threshold: float
    v_max: float
    sensing_range: float
    time_limit: float
    robot_start: np.ndarray
    robot_goal: np.ndarray
    robot_pos: np.ndarray
    robot_vel: np.ndarray
    human_pos: np.ndarray
    human_vel: np.ndarray
    human_radius: np.ndarray
    human_goal: np.ndarray
    visible: np.ndarray
    pred: np.ndarray
    truth_future: np.ndarray | None
    rewards: np.ndarray
    outcome: str
    policy: str = ""
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def num_steps(self) -> int:
        """T, the number of actions taken."""
        return int(self.robot_pos.shape[0] - 1)

    @property
    def num_humans(self) -> int:
        return int(self.human_pos.shape[1])
