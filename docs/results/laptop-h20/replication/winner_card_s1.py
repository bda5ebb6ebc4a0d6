# evonav-rd-genome: {"override":true,"terms":{"collision_penalty":{"w":34.92},"heading":{"w":0.08401},"intrusion":{"decay":0.3311,"radius":0.3452,"w":5.321},"path_deviation":{"w":0.1424},"social_speed":{"margin":0.6118,"w":0.4396},"success_bonus":{"w":4.077},"time_cost":{"w":0.005041},"timeout_penalty":{"w":6.858}},"v":1}
# Reward from library components; returns (total, components):
#   heading: pays velocity pointing at the goal, relative to the maximum speed
#   success_bonus: bonus when the goal is reached
#   collision_penalty: penalty when the robot touches a person
#   timeout_penalty: penalty on the last step before the time limit
#   intrusion: penalty for standing in a person's predicted position, larger for nearer-term predictions
#   social_speed: penalises speed while close to a person
#   path_deviation: penalises distance from the straight start-goal line
#   time_cost: a constant cost per step
import math
import numpy as np


def compute_reward_terms(inst, traj):
    # hyperparameters
    heading_w = 0.08401
    success_bonus_w = 4.077
    collision_penalty_w = 34.92
    timeout_penalty_w = 6.858
    intrusion_w = 5.321
    intrusion_radius = 0.3452
    intrusion_decay = 0.3311
    social_speed_w = 0.4396
    social_speed_margin = 0.6118
    path_deviation_w = 0.1424
    time_cost_w = 0.005041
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
    # intrusion
    before = reward
    preds = np.asarray(inst["human_predictions"], dtype=float)
    if preds.size > 0:
        pred_dist = np.linalg.norm(preds.reshape(preds.shape[0], -1, 2) - pos, axis=2)
        hit_k = np.any(pred_dist < intrusion_radius, axis=0)
        if np.any(hit_k):
            reward -= intrusion_w * intrusion_decay ** int(np.argmax(hit_k))
    terms['intrusion'] = float(reward - before)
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
