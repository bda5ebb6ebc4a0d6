# evonav-rd-genome: {"override":true,"terms":{"collision_penalty":{"w":7.378},"heading":{"w":0.3247},"path_deviation":{"w":0.08108},"safety_exp":{"scale":0.7911,"w":0.4231},"stall":{"eps":0.01983,"w":0.03395},"success_bonus":{"w":7.689},"timeout_penalty":{"w":2.899}},"v":1}
# Reward from library components; returns (total, components):
#   heading: pays velocity pointing at the goal, relative to the maximum speed
#   success_bonus: bonus when the goal is reached
#   collision_penalty: penalty when the robot touches a person
#   timeout_penalty: penalty on the last step before the time limit
#   safety_exp: distance-dependent penalty: strong when very close, gentle farther away
#   path_deviation: penalises distance from the straight start-goal line
#   stall: penalises standing still away from the goal
import math
import numpy as np


def compute_reward_terms(inst, traj):
    # hyperparameters
    heading_w = 0.3247
    success_bonus_w = 7.689
    collision_penalty_w = 7.378
    timeout_penalty_w = 2.899
    safety_exp_w = 0.4231
    safety_exp_scale = 0.7911
    path_deviation_w = 0.08108
    stall_w = 0.03395
    stall_eps = 0.01983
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
    # heading
    before = reward
    if d_goal > 1e-6:
        reward += heading_w * float(np.dot(vel, goal - pos)) / (d_goal * v_ref)
    terms['heading'] = float(reward - before)
    # timeout_penalty
    before = reward
    if (not reached) and float(inst["time"]) >= float(inst["time_limit"]) - dt:
        reward -= timeout_penalty_w
    terms['timeout_penalty'] = float(reward - before)
    # safety_exp
    before = reward
    if gaps.size > 0:
        reward -= safety_exp_w * float(np.max(np.exp(-np.maximum(gaps, 0.0) / safety_exp_scale)))
    terms['safety_exp'] = float(reward - before)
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
