# evonav-rd-genome: {"override":true,"terms":{"collision_penalty":{"w":18.08},"goal_distance":{"w":0.08051},"path_deviation":{"w":0.1005},"social_speed":{"margin":1.5,"w":0.05042},"success_bonus":{"w":8.334}},"v":1}
# Reward from library components; returns (total, components):
#   goal_distance: dense penalty on the remaining distance, relative to the start
#   success_bonus: bonus when the goal is reached
#   collision_penalty: penalty when the robot touches a person
#   social_speed: penalises speed while close to a person
#   path_deviation: penalises distance from the straight start-goal line
import math
import numpy as np


def compute_reward_terms(inst, traj):
    # hyperparameters
    goal_distance_w = 0.08051
    success_bonus_w = 8.334
    collision_penalty_w = 18.08
    social_speed_w = 0.05042
    social_speed_margin = 1.5
    path_deviation_w = 0.1005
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
    # goal_distance
    before = reward
    reward -= goal_distance_w * d_goal / max(float(np.linalg.norm(goal - start)), 1e-6)
    terms['goal_distance'] = float(reward - before)
    # social_speed
    before = reward
    if d_min < social_speed_margin:
        closeness = (social_speed_margin - max(d_min, 0.0)) / social_speed_margin
        reward -= social_speed_w * closeness * float(np.linalg.norm(vel)) / v_ref
    terms['social_speed'] = float(reward - before)
    # path_deviation
    before = reward
    seg = goal - start
    seg_len = float(np.linalg.norm(seg))
    if seg_len > 1e-6:
        rel = pos - start
        reward -= path_deviation_w * abs(float(seg[0] * rel[1] - seg[1] * rel[0])) / seg_len
    terms['path_deviation'] = float(reward - before)
    return float(reward), terms


def compute_reward(inst, traj):
    """The total of compute_reward_terms (its components are logged during training)."""
    out = compute_reward_terms(inst, traj)
    if not (isinstance(out, tuple) and len(out) == 2 and isinstance(out[1], dict)):
        raise TypeError("compute_reward must return (total, components) with components a dict")
    return out[0]
