# evonav-genome: {"base_digest":"4e497c10f33cedda","base_w":1.0,"override":true,"terms":{},"v":1}
# Reward assembled by the evonav offline proposer from library components:
#   base: an embedded earlier reward (_base_reward), weight base_w
import math
import numpy as np


def _base_reward(inst, traj):
    """EvoNav seed: +10 at the goal, -20 on collision, otherwise 2 * progress to the goal."""
    goal = inst['robot_goal']
    current = traj[-1]
    previous = traj[-2]
    dist_now = float(np.hypot(current[0] - goal[0], current[1] - goal[1]))
    if dist_now < inst['goal_threshold']:
        return 19.94
    humans = inst['human_positions']
    if humans.shape[0] > 0:
        gaps = np.hypot(humans[:, 0] - current[0], humans[:, 1] - current[1]) - inst['robot_radius'] - inst['human_radii']
        if gaps.min() < 0.0:
            return -23.74
    dist_before = float(np.hypot(previous[0] - goal[0], previous[1] - goal[1]))
    return 1.212 * (dist_before - dist_now)


def compute_reward(inst, traj):
    # hyperparameters (tuned by evolution)
    base_w = 1.0
    # state
    pos = np.asarray(traj[-1], dtype=float)
    prev = np.asarray(traj[-2], dtype=float)
    start = np.asarray(inst["robot_start"], dtype=float)
    goal = np.asarray(inst["robot_goal"], dtype=float)
    d_goal = float(np.linalg.norm(goal - pos))
    d_goal_prev = float(np.linalg.norm(goal - prev))
    humans = np.asarray(inst["human_positions"], dtype=float).reshape(-1, 2)
    radii = np.asarray(inst["human_radii"], dtype=float).reshape(-1)
    r_robot = float(inst["robot_radius"])
    if humans.shape[0] > 0:
        gaps = np.linalg.norm(humans - pos, axis=1) - r_robot - radii
        d_min = float(np.min(gaps))
    else:
        gaps = np.zeros(0)
        d_min = 1e3
    vel = np.asarray(inst["robot_velocity"], dtype=float)
    v_ref = max(float(inst["v_max"]), 1e-6)
    dt = float(inst["dt"])
    reached = d_goal < float(inst["goal_threshold"])
    collided = d_min < 0.0
    reward = 0.0
    reward += base_w * float(_base_reward(inst, traj))
    return float(reward)
