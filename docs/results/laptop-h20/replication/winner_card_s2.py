# evonav-rd-genome: {"override":true,"terms":{"collision_penalty":{"w":30.21},"goal_progress":{"w":6.28},"safety_exp":{"scale":0.5585,"w":1.753},"safety_linear":{"margin":0.2823,"w":3.671},"stall":{"eps":0.02637,"w":0.04222},"success_bonus":{"w":12.38},"time_cost":{"w":0.01078}},"v":1}
# Reward from library components; returns (total, components):
#   goal_progress: pays the decrease of the distance to the goal (potential shaping)
#   success_bonus: bonus when the goal is reached
#   collision_penalty: penalty when the robot touches a person
#   safety_linear: linear penalty inside a discomfort margin (CrowdNav++ style)
#   safety_exp: distance-dependent penalty: strong when very close, gentle farther away
#   time_cost: a constant cost per step
#   stall: penalises standing still away from the goal
import math
import numpy as np


def compute_reward_terms(inst, traj):
    # hyperparameters
    goal_progress_w = 6.28
    success_bonus_w = 12.38
    collision_penalty_w = 30.21
    safety_linear_w = 3.671
    safety_linear_margin = 0.2823
    safety_exp_w = 1.753
    safety_exp_scale = 0.5585
    time_cost_w = 0.01078
    stall_w = 0.04222
    stall_eps = 0.02637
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
    if reached:
        terms['success_bonus'] = float(success_bonus_w)
        return terms['success_bonus'], terms
    if collided:
        terms['collision_penalty'] = float(-collision_penalty_w)
        return terms['collision_penalty'], terms
    # goal_progress
    before = reward
    reward += goal_progress_w * (d_goal_prev - d_goal)
    terms['goal_progress'] = float(reward - before)
    # safety_linear
    before = reward
    if 0.0 <= d_min < safety_linear_margin:
        reward -= safety_linear_w * (safety_linear_margin - d_min)
    terms['safety_linear'] = float(reward - before)
    # safety_exp
    before = reward
    if gaps.size > 0:
        reward -= safety_exp_w * float(np.max(np.exp(-np.maximum(gaps, 0.0) / safety_exp_scale)))
    terms['safety_exp'] = float(reward - before)
    # time_cost
    before = reward
    reward -= time_cost_w
    terms['time_cost'] = float(reward - before)
    # stall
    before = reward
    if (not reached) and float(np.linalg.norm(pos - prev)) < stall_eps:
        reward -= stall_w
    terms['stall'] = float(reward - before)
    return float(reward), terms


def compute_reward(inst, traj):
    """The total of compute_reward_terms (its components are logged during training)."""
    out = compute_reward_terms(inst, traj)
    if not (isinstance(out, tuple) and len(out) == 2 and isinstance(out[1], dict)):
        raise TypeError("compute_reward must return (total, components) with components a dict")
    return out[0]
