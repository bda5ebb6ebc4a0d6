# evonav-rd-genome: {"override":false,"terms":{"collision_penalty":{"w":34.62},"goal_progress":{"w":1.218},"heading":{"w":0.1569},"safety_linear":{"margin":0.1143,"w":4.128},"social_speed":{"margin":0.8698,"w":0.1787},"success_bonus":{"w":18.36}},"v":1}
# Reward from library components; returns (total, components):
#   goal_progress: pays the decrease of the distance to the goal (potential shaping)
#   heading: pays velocity pointing at the goal, relative to the maximum speed
#   success_bonus: bonus when the goal is reached
#   collision_penalty: penalty when the robot touches a person
#   safety_linear: linear penalty inside a discomfort margin (CrowdNav++ style)
#   social_speed: penalises speed while close to a person
import math
import numpy as np


def compute_reward_terms(inst, traj):
    # hyperparameters
    goal_progress_w = 1.218
    heading_w = 0.1569
    success_bonus_w = 18.36
    collision_penalty_w = 34.62
    safety_linear_w = 4.128
    safety_linear_margin = 0.1143
    social_speed_w = 0.1787
    social_speed_margin = 0.8698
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
    # goal_progress
    before = reward
    reward += goal_progress_w * (d_goal_prev - d_goal)
    terms['goal_progress'] = float(reward - before)
    # heading
    before = reward
    if d_goal > 1e-6:
        reward += heading_w * float(np.dot(vel, goal - pos)) / (d_goal * v_ref)
    terms['heading'] = float(reward - before)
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
    # social_speed
    before = reward
    if d_min < social_speed_margin:
        closeness = (social_speed_margin - max(d_min, 0.0)) / social_speed_margin
        reward -= social_speed_w * closeness * float(np.linalg.norm(vel)) / v_ref
    terms['social_speed'] = float(reward - before)
    return float(reward), terms


def compute_reward(inst, traj):
    """The total of compute_reward_terms (its components are logged during training)."""
    out = compute_reward_terms(inst, traj)
    if not (isinstance(out, tuple) and len(out) == 2 and isinstance(out[1], dict)):
        raise TypeError("compute_reward must return (total, components) with components a dict")
    return out[0]
