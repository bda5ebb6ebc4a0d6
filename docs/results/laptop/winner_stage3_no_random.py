# evonav-genome: {"base_digest":"692c5eaee44cbcdc","base_w":1.0,"override":true,"terms":{"collision_penalty":{"w":11.99},"proximity_goal":{"gain":1.354,"scale":1.341,"w":0.8469},"safety_exp":{"scale":0.506,"w":0.8003},"time_cost":{"w":0.01124}},"v":1}
# Reward assembled by the evonav offline proposer from library components:
#   proximity_goal: progress whose weight grows as the goal gets closer (proximity-aware goal prioritisation)
#   collision_penalty: penalty when the robot touches a person
#   safety_exp: distance-dependent penalty: strong when very close, gentle farther away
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
        return 10.0
    humans = inst['human_positions']
    if humans.shape[0] > 0:
        gaps = np.hypot(humans[:, 0] - current[0], humans[:, 1] - current[1]) - inst['robot_radius'] - inst['human_radii']
        if gaps.min() < 0.0:
            return -25.32
    dist_before = float(np.hypot(previous[0] - goal[0], previous[1] - goal[1]))
    return 1.242 * (dist_before - dist_now)


def compute_reward(inst, traj):
    # hyperparameters (tuned by evolution)
    proximity_goal_w = 0.8469
    proximity_goal_gain = 1.354
    proximity_goal_scale = 1.341
    collision_penalty_w = 11.99
    safety_exp_w = 0.8003
    safety_exp_scale = 0.506
    time_cost_w = 0.01124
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
    # proximity_goal
    reward += proximity_goal_w * (d_goal_prev - d_goal) * (1.0 + proximity_goal_gain * math.exp(-d_goal / proximity_goal_scale))
    # safety_exp
    if gaps.size > 0:
        reward -= safety_exp_w * float(np.max(np.exp(-np.maximum(gaps, 0.0) / safety_exp_scale)))
    # time_cost
    reward -= time_cost_w
    return float(reward)
