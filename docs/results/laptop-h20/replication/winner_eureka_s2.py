# evonav-rd-genome: {"override":true,"terms":{"collision_penalty":{"w":20.43},"goal_progress":{"w":3.383},"path_deviation":{"w":0.2228},"proximity_goal":{"gain":1.25,"scale":2.242,"w":1.222},"safety_exp":{"scale":0.5199,"w":1.183},"social_speed":{"margin":0.9604,"w":0.08129},"success_bonus":{"w":12.23},"time_cost":{"w":0.005647}},"v":1}
# Reward from library components; returns (total, components):
#   goal_progress: pays the decrease of the distance to the goal (potential shaping)
#   proximity_goal: progress whose weight grows as the goal gets closer (proximity-aware goal prioritisation)
#   success_bonus: bonus when the goal is reached
#   collision_penalty: penalty when the robot touches a person
#   safety_exp: distance-dependent penalty: strong when very close, gentle farther away
#   social_speed: penalises speed while close to a person
#   path_deviation: penalises distance from the straight start-goal line
#   time_cost: a constant cost per step
import math
import numpy as np


def compute_reward_terms(inst, traj):
    # hyperparameters
    goal_progress_w = 3.383
    proximity_goal_w = 1.222
    proximity_goal_gain = 1.25
    proximity_goal_scale = 2.242
    success_bonus_w = 12.23
    collision_penalty_w = 20.43
    safety_exp_w = 1.183
    safety_exp_scale = 0.5199
    social_speed_w = 0.08129
    social_speed_margin = 0.9604
    path_deviation_w = 0.2228
    time_cost_w = 0.005647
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
    # proximity_goal
    before = reward
    reward += proximity_goal_w * (d_goal_prev - d_goal) * (1.0 + proximity_goal_gain * math.exp(-d_goal / proximity_goal_scale))
    terms['proximity_goal'] = float(reward - before)
    # safety_exp
    before = reward
    if gaps.size > 0:
        reward -= safety_exp_w * float(np.max(np.exp(-np.maximum(gaps, 0.0) / safety_exp_scale)))
    terms['safety_exp'] = float(reward - before)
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
