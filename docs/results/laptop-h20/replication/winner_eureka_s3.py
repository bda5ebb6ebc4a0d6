# evonav-rd-genome: {"override":true,"terms":{"collision_penalty":{"w":34.46},"goal_progress":{"w":1.63},"intrusion":{"decay":0.1565,"radius":0.4361,"w":2.65},"path_deviation":{"w":0.2749},"safety_linear":{"margin":0.3699,"w":4.001},"success_bonus":{"w":4.205}},"v":1}
# Reward from library components; returns (total, components):
#   goal_progress: pays the decrease of the distance to the goal (potential shaping)
#   success_bonus: bonus when the goal is reached
#   collision_penalty: penalty when the robot touches a person
#   safety_linear: linear penalty inside a discomfort margin (CrowdNav++ style)
#   intrusion: penalty for standing in a person's predicted position, larger for nearer-term predictions
#   path_deviation: penalises distance from the straight start-goal line
import math
import numpy as np


def compute_reward_terms(inst, traj):
    # hyperparameters
    goal_progress_w = 1.63
    success_bonus_w = 4.205
    collision_penalty_w = 34.46
    safety_linear_w = 4.001
    safety_linear_margin = 0.3699
    intrusion_w = 2.65
    intrusion_radius = 0.4361
    intrusion_decay = 0.1565
    path_deviation_w = 0.2749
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
    # intrusion
    before = reward
    preds = np.asarray(inst["human_predictions"], dtype=float)
    if preds.size > 0:
        pred_dist = np.linalg.norm(preds.reshape(preds.shape[0], -1, 2) - pos, axis=2)
        hit_k = np.any(pred_dist < intrusion_radius, axis=0)
        if np.any(hit_k):
            reward -= intrusion_w * intrusion_decay ** int(np.argmax(hit_k))
    terms['intrusion'] = float(reward - before)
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
