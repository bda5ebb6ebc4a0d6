"""Reward-component logging: the sanitiser, the window callback and a real (tiny) training."""

from __future__ import annotations

import math

import numpy as np

from evonav.rl.components import (MAX_COMPONENTS, ComponentLog, clean_components, summarise)

TERMS = '''
import numpy as np

def compute_reward_terms(inst, traj):
    d = float(np.linalg.norm(traj[-1] - inst["robot_goal"]))
    terms = {"progress": -0.01 * d, "const": 0.5, "bad": float("nan"), 3: 1.0}
    return terms["progress"] + terms["const"], terms

def compute_reward(inst, traj):
    return compute_reward_terms(inst, traj)[0]
'''


def test_clean_components_is_bounded_and_numeric():
    parts = {f"c{i:02d}": float(i) for i in range(MAX_COMPONENTS + 5)}
    parts.update({"x": "text", "y": True, "z": np.float32(2.0), "w": np.array(3.0),
                  "v": np.array([1.0, 2.0]), "inf": math.inf, "big": 1e9, 7: 1.0})
    out, invalid, dropped = clean_components(parts, max_abs=1e6)
    assert 0 < len(out) <= MAX_COMPONENTS and dropped == len(parts) - 1 - MAX_COMPONENTS
    assert all(isinstance(v, float) and math.isfinite(v) for v in out.values())
    assert invalid >= 1  # the int key at least
    out2, inv2, _ = clean_components({"a b/c" * 20: 1.0, "ok": np.int64(3)})
    assert set(out2) == {"a_b_c" * 8, "ok"} and out2["ok"] == 3.0 and inv2 == 0
    assert clean_components([1, 2]) == ({}, 1, 0)
    assert clean_components({"SR": 1.0, "total": 2.0})[0] == {"c_SR": 1.0, "c_total": 2.0}


def test_log_windows_and_summary():
    log = ComponentLog()
    for v in (1.0, 3.0):
        log.add(v, {"a": v})
    w1 = log.take_window()
    log.add(5.0, {"a": 5.0, "b": -1.0})
    w2 = log.take_window()
    assert w1 == {"a": 2.0, "total": 2.0} and w2 == {"a": 5.0, "b": -1.0, "total": 5.0}
    log.add(1.0, {"a": 1.0})
    log.add(3.0, {})  # "a" absent on this step: counts 0
    assert log.take_window() == {"a": 0.5, "total": 2.0}
    s = summarise([{"env_steps": 1, **w1}, {"env_steps": 2, **w2}])
    assert s["a"]["values"] == [2.0, 5.0] and s["a"]["max"] == 5.0 and s["a"]["min"] == 2.0
    assert s["b"]["values"] == [-1.0]


def test_training_logs_components_every_tenth(tmp_path):
    from evonav.rl.train import RewardSpec, train_candidate
    from evonav.sim.config import SimConfig

    spec = RewardSpec(kind="candidate", name="terms", source=TERMS,
                      components="compute_reward_terms")
    r = train_candidate(spec, {"preset": "a2c_proxy", "num_envs": 4}, "proxy_a2c",
                        SimConfig(human_num=3), 400, 0, tmp_path / "run")
    assert r.ok, r.failure
    comp = r.extra["components"]
    assert len(comp["rows"]) == 10
    assert comp["invalid"] > 0  # the NaN value and the int key, on every step
    row = comp["rows"][0]
    assert set(row) >= {"env_steps", "progress", "const", "total"} and "bad" not in row
    assert abs(row["const"] - 0.5) < 1e-12
    assert (tmp_path / "run" / "components.csv").is_file()
    # without the components field nothing is logged and the spec dict is unchanged
    plain = RewardSpec(kind="candidate", name="p", source=TERMS)
    assert "components" not in plain.to_dict()


def test_component_and_curve_callbacks_tally_outcomes_alike():
    """One outcome reading and tally (``rl.curve``) for the learning curve and the component log:
    both give the same SR on a hand-built info list, including outcome spellings and keys the
    component log used to miss (``reach_goal``, ``event``)."""
    from evonav.rl.components import ComponentCallback
    from evonav.rl.curve import curve_callback, episode_outcome, outcome_rates

    ep = {"r": 1.0, "l": 10.0}
    infos = [{"episode": ep, "outcome": "success"}, {"episode": ep, "outcome": "Collision"},
             {"episode": ep, "outcome": "timeout"}, {"episode": ep, "outcome": "ReachGoal"},
             {"episode": ep, "outcome": "reach_goal"}, {"episode": ep, "event": "goal"},
             {"episode": ep, "outcome": ""}, {"outcome": "success"},  # no episode: not counted
             {"episode": ep, "status": "collision_human"}]
    assert [episode_outcome(i) for i in infos] == [
        "success", "collision", "timeout", "success", "success", "success", "", "success",
        "collision"]
    curve = curve_callback(n_rows=1, total=10_000)
    comp = ComponentCallback(ComponentLog(), total_steps=10_000)
    for cb in (curve, comp):
        cb.locals, cb.num_timesteps = {"infos": infos}, 8
        cb._on_step()
        cb.flush()
    c, k = curve.rows[-1], comp.rows[-1]
    assert c["episodes"] == k["episodes"] == 8.0
    assert c["SR"] == k["SR"] == 4 / 8
    assert (c["CR"], c["TR"]) == (2 / 8, 1 / 8)
    assert {n: c[n] for n in ("SR", "CR", "TR")} == outcome_rates(
        [episode_outcome(i) for i in infos if "episode" in i])
    assert all(math.isnan(v) for v in outcome_rates([]).values())
