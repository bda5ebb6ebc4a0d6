# evonav-rd-genome: {"override":true,"terms":{"collision_penalty":{"w":16.05},"heading":{"w":0.3123},"path_deviation":{"w":0.04637},"proximity_goal":{"gain":3.558,"scale":4.327,"w":0.948},"safety_linear":{"margin":0.5178,"w":7.62},"stall":{"eps":0.0255,"w":0.03405},"success_bonus":{"w":35.22}},"v":1}
# Reward from library components; returns (total, components):
#   proximity_goal: progress whose weight grows as the goal gets closer (proximity-aware goal prioritisation)
#   heading: pays velocity pointing at the goal, relative to the maximum speed
#   success_bonus: bonus when the goal is reached
#   collision_penalty: penalty when the robot touches a person
#   safety_linear: linear penalty inside a discomfort margin (CrowdNav++ style)
#   path_deviation: penalises distance from the straight start-goal line
#   stall: penalises standing still away from the goal
import math
import numpy as np


def compute_reward_terms(inst, traj):
    # hyperparameters
    proximity_goal_w = 0.948
    proximity_goal_gain = 3.558
    proximity_goal_scale = 4.327
    heading_w = 0.3123
    success_bonus_w = 35.22
    collision_penalty_w = 16.05
    safety_linear_w = 7.62
    safety_linear_margin = 0.5178
    path_deviation_w = 0.04637
    stall_w = 0.03405
    stall_eps = 0.0255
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
    # proximity_goal
    before = reward
    reward += proximity_goal_w * (d_goal_prev - d_goal) * (1.0 + proximity_goal_gain * math.exp(-d_goal / proximity_goal_scale))
    terms['proximity_goal'] = float(reward - before)
    # heading
    before = reward
    if d_goal > 1e-6:
        reward += heading_w * float(np.dot(vel, goal - pos)) / (d_goal * v_ref)
    terms['heading'] = float(reward - before)
    # safety_linear
    before = reward
    if 0.0 <= d_min < safety_linear_margin:
        reward -= safety_linear_w * (safety_linear_margin - d_min)
    terms['safety_linear'] = float(reward - before)
    # path_deviation
    before = reward
    seg = goal - start
    seg_len = float(np.linalg.norm(seg))
    if seg_len > 1e-6:
        rel = pos - start
        reward -= path_deviation_w * abs(float(seg[0] * rel[1] - seg[1] * rel[0])) / seg_len
    terms['path_deviation'] = float(reward - before)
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
