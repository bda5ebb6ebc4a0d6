# evonav-rd-genome: {"override":false,"terms":{"collision_penalty":{"w":9.452},"goal_distance":{"w":0.05622},"safety_exp":{"scale":0.2428,"w":0.3471},"success_bonus":{"w":5.268},"time_cost":{"w":0.00839}},"v":1}
# Reward from library components; returns (total, components):
#   goal_distance: dense penalty on the remaining distance, relative to the start
#   success_bonus: bonus when the goal is reached
#   collision_penalty: penalty when the robot touches a person
#   safety_exp: distance-dependent penalty: strong when very close, gentle farther away
#   time_cost: a constant cost per step
import math
import numpy as np


def compute_reward_terms(inst, traj):
    # hyperparameters
    goal_distance_w = 0.05622
    success_bonus_w = 5.268
    collision_penalty_w = 9.452
    safety_exp_w = 0.3471
    safety_exp_scale = 0.2428
    time_cost_w = 0.00839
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
    terms = {}
    # goal_distance
    before = reward
    reward -= goal_distance_w * d_goal / max(float(np.linalg.norm(goal - start)), 1e-6)
    terms['goal_distance'] = float(reward - before)
    # success_bonus
    before = reward
    if reached:
        reward += success_bonus_w
    terms['success_bonus'] = float(reward - before)
    # collision_penalty
    before = reward
    if collided:
        reward -= collision_penalty_w
    terms['collision_penalty'] = float(reward - before)
    # safety_exp
    before = reward
    if gaps.size > 0:
        reward -= safety_exp_w * float(np.max(np.exp(-np.maximum(gaps, 0.0) / safety_exp_scale)))
    terms['safety_exp'] = float(reward - before)
    # time_cost
    before = reward
    reward -= time_cost_w
    terms['time_cost'] = float(reward - before)
    return float(reward), terms


def compute_reward(inst, traj):
    """The total of compute_reward_terms (its components are logged during training)."""
    out = compute_reward_terms(inst, traj)
    if not (isinstance(out, tuple) and len(out) == 2 and isinstance(out[1], dict)):
        raise TypeError("compute_reward must return (total, components) with components a dict")
    return out[0]
