# evonav-rd-genome: {"override":false,"terms":{"collision_penalty":{"w":21.21},"goal_distance":{"w":0.02374},"proximity_goal":{"gain":1.719,"scale":2.355,"w":0.7414},"smoothness":{"w":0.05217},"social_speed":{"margin":0.4048,"w":0.6495},"success_bonus":{"w":13.88},"timeout_penalty":{"w":8.707}},"v":1}
# Reward from library components; returns (total, components):
#   proximity_goal: progress whose weight grows as the goal gets closer (proximity-aware goal prioritisation)
#   goal_distance: dense penalty on the remaining distance, relative to the start
#   success_bonus: bonus when the goal is reached
#   collision_penalty: penalty when the robot touches a person
#   timeout_penalty: penalty on the last step before the time limit
#   social_speed: penalises speed while close to a person
#   smoothness: penalises changes of velocity between consecutive steps
import math
import numpy as np


def compute_reward_terms(inst, traj):
    # hyperparameters
    proximity_goal_w = 0.7414
    proximity_goal_gain = 1.719
    proximity_goal_scale = 2.355
    goal_distance_w = 0.02374
    success_bonus_w = 13.88
    collision_penalty_w = 21.21
    timeout_penalty_w = 8.707
    social_speed_w = 0.6495
    social_speed_margin = 0.4048
    smoothness_w = 0.05217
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
    # social_speed
    before = reward
    if d_min < social_speed_margin:
        closeness = (social_speed_margin - max(d_min, 0.0)) / social_speed_margin
        reward -= social_speed_w * closeness * float(np.linalg.norm(vel)) / v_ref
    terms['social_speed'] = float(reward - before)
    # smoothness
    before = reward
    if len(traj) >= 3:
        older = np.asarray(traj[-3], dtype=float)
        reward -= smoothness_w * float(np.linalg.norm((pos - prev) - (prev - older))) / dt
    terms['smoothness'] = float(reward - before)
    return float(reward), terms


def compute_reward(inst, traj):
    """The total of compute_reward_terms (its components are logged during training)."""
    out = compute_reward_terms(inst, traj)
    if not (isinstance(out, tuple) and len(out) == 2 and isinstance(out[1], dict)):
        raise TypeError("compute_reward must return (total, components) with components a dict")
    return out[0]
