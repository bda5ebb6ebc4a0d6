# evonav-genome: {"base_digest":"c105c166bce15565","base_w":1.0,"override":false,"terms":{"collision_penalty":{"w":44.96},"heading":{"w":0.2268},"safety_exp":{"scale":0.4802,"w":0.4779},"success_bonus":{"w":10.54},"time_cost":{"w":0.01385}},"v":1}
# Reward assembled by the evonav offline proposer from library components:
#   heading: pays velocity pointing at the goal, relative to the maximum speed
#   success_bonus: bonus when the goal is reached
#   collision_penalty: penalty when the robot touches a person
#   safety_exp: distance-dependent penalty: strong when very close, gentle farther away
#   time_cost: a constant cost per step
#   base: an embedded earlier reward (_base_reward), weight base_w
import math
import numpy as np


def _base_reward(inst, traj):
    """EvoNav seed: +10 at the goal, -20 on collision, otherwise 2 * progress to the goal."""
    goal = inst['robot_goal']
    current = traj[-1]
    previous = traj[-2]
    dist_now = float(np.hypot(current[0] - goal[0], current[1] - goal[1]))
    if dist_now < inst['goal_threshold']:
        return 10.0
    humans = inst['human_positions']
    if humans.shape[0] > 0:
        gaps = np.hypot(humans[:, 0] - current[0], humans[:, 1] - current[1]) - inst['robot_radius'] - inst['human_radii']
        if gaps.min() < 0.0:
            return -16.72
    dist_before = float(np.hypot(previous[0] - goal[0], previous[1] - goal[1]))
    return 1.397 * (dist_before - dist_now)


def compute_reward(inst, traj):
    # hyperparameters (tuned by evolution)
    heading_w = 0.2268
    success_bonus_w = 10.54
    collision_penalty_w = 44.96
    safety_exp_w = 0.4779
    safety_exp_scale = 0.4802
    time_cost_w = 0.01385
    base_w = 1.0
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
    reward += base_w * float(_base_reward(inst, traj))
    # heading
    if d_goal > 1e-6:
        reward += heading_w * float(np.dot(vel, goal - pos)) / (d_goal * v_ref)
    # success_bonus
    if reached:
        reward += success_bonus_w
    # collision_penalty
    if collided:
        reward -= collision_penalty_w
    # safety_exp
    if gaps.size > 0:
        reward -= safety_exp_w * float(np.max(np.exp(-np.maximum(gaps, 0.0) / safety_exp_scale)))
    # time_cost
    reward -= time_cost_w
    return float(reward)
