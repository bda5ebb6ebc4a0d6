# evonav-rd-genome: {"override":false,"terms":{"collision_penalty":{"w":33.59},"path_deviation":{"w":0.08808},"proximity_goal":{"gain":1.809,"scale":4.154,"w":1.501},"safety_linear":{"margin":0.2489,"w":2.118},"success_bonus":{"w":7.43},"time_cost":{"w":0.03404}},"v":1}
# Reward from library components; returns (total, components):
#   proximity_goal: progress whose weight grows as the goal gets closer (proximity-aware goal prioritisation)
#   success_bonus: bonus when the goal is reached
#   collision_penalty: penalty when the robot touches a person
#   safety_linear: linear penalty inside a discomfort margin (CrowdNav++ style)
#   path_deviation: penalises distance from the straight start-goal line
#   time_cost: a constant cost per step
import math
import numpy as np


def compute_reward_terms(inst, traj):
    # hyperparameters
    proximity_goal_w = 1.501
    proximity_goal_gain = 1.809
    proximity_goal_scale = 4.154
    success_bonus_w = 7.43
    collision_penalty_w = 33.59
    safety_linear_w = 2.118
    safety_linear_margin = 0.2489
    path_deviation_w = 0.08808
    time_cost_w = 0.03404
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
    # proximity_goal
    before = reward
    reward += proximity_goal_w * (d_goal_prev - d_goal) * (1.0 + proximity_goal_gain * math.exp(-d_goal / proximity_goal_scale))
    terms['proximity_goal'] = float(reward - before)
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
