# evonav-rd-genome: {"override":false,"terms":{"collision_penalty":{"w":36.14},"goal_distance":{"w":0.1086},"goal_progress":{"w":1.184},"safety_linear":{"margin":0.2766,"w":2.356},"smoothness":{"w":0.03934},"stall":{"eps":0.02974,"w":0.07671},"success_bonus":{"w":9.835},"timeout_penalty":{"w":2.951}},"v":1}
# Reward from library components; returns (total, components):
#   goal_progress: pays the decrease of the distance to the goal (potential shaping)
#   goal_distance: dense penalty on the remaining distance, relative to the start
#   success_bonus: bonus when the goal is reached
#   collision_penalty: penalty when the robot touches a person
#   timeout_penalty: penalty on the last step before the time limit
#   safety_linear: linear penalty inside a discomfort margin (CrowdNav++ style)
#   smoothness: penalises changes of velocity between consecutive steps
#   stall: penalises standing still away from the goal
import math
import numpy as np


def compute_reward_terms(inst, traj):
    # hyperparameters
    goal_progress_w = 1.184
    goal_distance_w = 0.1086
    success_bonus_w = 9.835
    collision_penalty_w = 36.14
    timeout_penalty_w = 2.951
    safety_linear_w = 2.356
    safety_linear_margin = 0.2766
    smoothness_w = 0.03934
    stall_w = 0.07671
    stall_eps = 0.02974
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
    # timeout_penalty
    before = reward
    if (not reached) and float(inst["time"]) >= float(inst["time_limit"]) - dt:
        reward -= timeout_penalty_w
    terms['timeout_penalty'] = float(reward - before)
    # safety_linear
    before = reward
    if 0.0 <= d_min < safety_linear_margin:
        reward -= safety_linear_w * (safety_linear_margin - d_min)
    terms['safety_linear'] = float(reward - before)
    # smoothness
    before = reward
    if len(traj) >= 3:
        older = np.asarray(traj[-3], dtype=float)
        reward -= smoothness_w * float(np.linalg.norm((pos - prev) - (prev - older))) / dt
    terms['smoothness'] = float(reward - before)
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
