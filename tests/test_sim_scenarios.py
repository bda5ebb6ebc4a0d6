"""Circle-crossing scenarios: CrowdNav++'s rules, per-seed reproducibility in any batch slot."""

from __future__ import annotations

import numpy as np

from evonav.sim.config import SimConfig
from evonav.sim.scenarios import episode_rng, goal_changes, initial_scene
from evonav.sim.world import World


def test_initial_scene_rules():
    cfg = SimConfig()
    for seed in range(20):
        s = initial_scene(episode_rng(seed), cfg)
        assert np.all(np.abs(s.robot_start) <= 6) and np.all(np.abs(s.robot_goal) <= 6)
        assert np.linalg.norm(s.robot_start - s.robot_goal) >= 8
        np.testing.assert_allclose(s.goal, -s.pos)
        # start = R (cos, sin) + one-sided noise in [0, 2]
        rc = cfg.circle_radius
        r = np.linalg.norm(s.pos - 1.0, axis=1)  # centre of the noise square is +1
        assert np.all(r > rc - np.sqrt(2) - 1e-9) and np.all(r < rc + np.sqrt(2) + 1e-9)
        assert np.all((s.radius >= 0.3) & (s.radius <= 0.5))
        assert np.all((s.v_pref >= 0.5) & (s.v_pref <= 1.5))
        assert np.all((s.nd_draws >= 5) & (s.nd_draws <= 10))
        for i in range(cfg.human_num):
            for j in range(i):
                md = s.radius[i] + s.radius[j] + 0.25
                assert np.linalg.norm(s.pos[i] - s.pos[j]) >= md
                assert np.linalg.norm(s.pos[i] - s.goal[j]) >= md
            md = s.radius[i] + 0.3 + 0.25
            assert np.linalg.norm(s.pos[i] - s.robot_start) >= md
            assert np.linalg.norm(s.pos[i] - s.robot_goal) >= md


def test_no_random_attributes_fixed():
    s = initial_scene(episode_rng(3), SimConfig.preset("no_random"))
    assert np.all(s.radius == 0.3) and np.all(s.v_pref == 1.0) and np.all(np.isnan(s.nd_draws))


def test_same_seed_same_scene_and_goal_changes():
    cfg = SimConfig()
    a, b = episode_rng(42), episode_rng(42)
    sa, sb = initial_scene(a, cfg), initial_scene(b, cfg)
    np.testing.assert_array_equal(sa.pos, sb.pos)
    ga, gb = sa.goal.copy(), sb.goal.copy()
    ca = goal_changes(a, cfg, sa.robot_start, sa.robot_goal, sa.pos, ga, sa.radius, sa.v_pref)
    cb = goal_changes(b, cfg, sb.robot_start, sb.robot_goal, sb.pos, gb, sb.radius, sb.v_pref)
    assert ca == cb and 0 < len(ca) < cfg.human_num
    np.testing.assert_array_equal(ga, gb)
    changed = np.zeros(cfg.human_num, bool)
    changed[ca] = True
    np.testing.assert_array_equal(ga[~changed], sa.goal[~changed])
    assert not np.allclose(ga[changed], sa.goal[changed])


def _play(world: World, steps: int) -> dict[int, np.ndarray]:
    """Step with a fixed per-seed action sequence, returning robot+human positions per seed."""
    out = {}
    traj = {int(s): [] for s in world.seeds}
    for t in range(steps):
        acts = np.zeros((world.num_envs, 2))
        for i, s in enumerate(world.seeds):
            ang = 0.37 * t + 0.1 * (int(s) % 7)
            acts[i] = 0.4 * np.array([np.cos(ang), np.sin(ang)])
        if not world.active.any():
            break
        live = world.active.copy()
        world.step(acts)
        for i, s in enumerate(world.seeds):
            if live[i]:
                traj[int(s)].append(np.concatenate([world.robot_pos[i], world.human_pos[i].ravel(),
                                                    world.human_goal[i].ravel(), [world.outcome[i]]]))
        world.deactivate(np.nonzero(world.done)[0])
    for s, v in traj.items():
        out[s] = np.array(v)
    return out


def test_episode_independent_of_batch_position_and_size():
    cfg = SimConfig(human_num=8)
    seeds = [11, 12, 13]
    w3 = World(cfg, 3)
    w3.reset([0, 1, 2], seeds)
    w3r = World(cfg, 3)
    w3r.reset([0, 1, 2], seeds[::-1])
    w1 = World(cfg, 1)
    w1.reset([0], [12])
    # 60 steps (or the end of the episode): goal changes at 20, 40 and 60 included
    a, b, c = _play(w3, 60), _play(w3r, 60), _play(w1, 60)
    for s in seeds:
        np.testing.assert_array_equal(a[s], b[s])
    np.testing.assert_array_equal(a[12], c[12])
    assert w3.num_goal_changes.sum() > 0


def _crowdnav_reference(seed: int, cfg: SimConfig):
    """CrowdNav++'s reset draws, written against numpy's legacy API the way its code calls it
    (np.random.seed; uniform(-6, 6, 4) until >= 8 apart; randint(20, 21); per human: neighbour
    range U(5,10) in the Agent constructor, v_pref, radius, then angle / noise tries)."""
    rs = np.random.RandomState(seed)
    while True:
        px, py, gx, gy = rs.uniform(-cfg.arena_size, cfg.arena_size, 4)
        if np.linalg.norm([px - gx, py - gy]) >= 8:
            break
    rs.randint(low=cfg.human_num, high=cfg.human_num + 1)
    agents = [(px, py, gx, gy, 0.3)]
    humans = []
    for _ in range(cfg.human_num):
        rs.uniform(5, 10)
        v_pref = rs.uniform(0.5, 1.5)
        radius = rs.uniform(0.3, 0.5)
        while True:
            angle = rs.random() * np.pi * 2
            hx = cfg.circle_radius * np.cos(angle) + rs.uniform(0, 1) * 2
            hy = cfg.circle_radius * np.sin(angle) + rs.uniform(0, 1) * 2
            if not any(np.linalg.norm((hx - a[0], hy - a[1])) < radius + a[4] + 0.25 or
                       np.linalg.norm((hx - a[2], hy - a[3])) < radius + a[4] + 0.25
                       for a in agents):
                break
        agents.append((hx, hy, -hx, -hy, radius))
        humans.append((hx, hy, radius, v_pref))
    # one round of update_human_goals_randomly (crowd_sim.py), humans still at their starts
    for k in range(1, len(agents)):
        hx, hy, _, _, radius = agents[k]
        v_pref = humans[k - 1][3]
        if rs.random() <= 0.5:
            others = [a for j, a in enumerate(agents) if j != k]
            while True:
                angle = rs.random() * np.pi * 2
                gxn = (rs.random() - 0.5) * v_pref
                gyn = (rs.random() - 0.5) * v_pref
                ngx = cfg.circle_radius * np.cos(angle) + gxn
                ngy = cfg.circle_radius * np.sin(angle) + gyn
                if not any(np.linalg.norm((ngx - a[0], ngy - a[1])) < radius + a[4] + 0.25 or
                           np.linalg.norm((ngx - a[2], ngy - a[3])) < radius + a[4] + 0.25
                           for a in others):
                    break
            agents[k] = (hx, hy, ngx, ngy, radius)
    goals = np.array([a[2:4] for a in agents[1:]])
    return np.array([px, py, gx, gy]), np.array(humans), goals, rs.random()


def test_stream_reproduces_crowdnav_draw_order():
    cfg = SimConfig()
    for seed in (1425, 1427, 2425):
        robot, humans, goals, next_u = _crowdnav_reference(seed, cfg)
        rng = episode_rng(seed)
        s = initial_scene(rng, cfg)
        g = s.goal.copy()
        goal_changes(rng, cfg, s.robot_start, s.robot_goal, s.pos, g, s.radius, s.v_pref)
        np.testing.assert_array_equal(g, goals)
        np.testing.assert_array_equal(np.concatenate([s.robot_start, s.robot_goal]), robot)
        np.testing.assert_array_equal(s.pos, humans[:, :2])
        np.testing.assert_array_equal(s.radius, humans[:, 2])
        np.testing.assert_array_equal(s.v_pref, humans[:, 3])
        assert rng.next() == next_u    # the stream continues exactly where CrowdNav++'s would
