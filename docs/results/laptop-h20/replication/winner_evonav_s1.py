# evonav-genome: {"base_digest":"84c269753e67ba57","base_w":1.0,"override":true,"terms":{"collision_penalty":{"w":28.07},"goal_progress":{"w":1.133},"safety_linear":{"margin":0.09817,"w":4.934},"time_cost":{"w":0.009522}},"v":1}
# Reward assembled by the evonav offline proposer from library components:
#   goal_progress: pays the decrease of the distance to the goal (potential shaping)
#   collision_penalty: penalty when the robot touches a person
#   safety_linear: linear penalty inside a discomfort margin (CrowdNav++ style)
#   time_cost: a constant cost per step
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
        return 7.496
    humans = inst['human_positions']
    if humans.shape[0] > 0:
        gaps = np.hypot(humans[:, 0] - current[0], humans[:, 1] - current[1]) - inst['robot_radius'] - inst['human_radii']
        if gaps.min() < 0.0:
            return -16.95
    dist_before = float(np.hypot(previous[0] - goal[0], previous[1] - goal[1]))
    return 1.087 * (dist_before - dist_now)


def compute_reward(inst, traj):
    # hyperparameters (tuned by evolution)
    goal_progress_w = 1.133
    collision_penalty_w = 28.07
    safety_linear_w = 4.934
    safety_linear_margin = 0.09817
    time_cost_w = 0.009522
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
    if collided:
        return float(-collision_penalty_w)
    reward += base_w * float(_base_reward(inst, traj))
    # goal_progress
    reward += goal_progress_w * (d_goal_prev - d_goal)
    # safety_linear
    if 0.0 <= d_min < safety_linear_margin:
        reward -= safety_linear_w * (safety_linear_margin - d_min)
    # time_cost
    reward -= time_cost_w
    return float(reward)
