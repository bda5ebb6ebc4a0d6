"""SimConfig: defaults, presets, from_dict validation."""

from __future__ import annotations

import math

import pytest

from evonav.sim.config import SimConfig


def test_defaults_are_crowdnav_values():
    c = SimConfig()
    assert (c.dt, c.time_limit, c.human_num, c.max_human_num, c.predict_steps) == (0.25, 50.0, 20, 20, 5)
    assert c.circle_radius == pytest.approx(6 * math.sqrt(2))
    assert c.max_steps == 196            # CrowdNav++ times out at t >= 49 s
    assert c.goal_change_every == 20
    assert c.max_neighbors == 19
    assert c.orca_pad == pytest.approx(0.16)
    assert SimConfig(timeout_margin=0.0).max_steps == 200


def test_presets():
    r = SimConfig.preset("random")
    n = SimConfig.preset("no_random", human_num=5)
    assert r.randomize_attributes and r.random_goal_changing and r.end_goal_changing
    assert not n.randomize_attributes and not n.random_goal_changing and n.end_goal_changing
    assert n.setting == "no_random" and n.human_num == 5
    with pytest.raises(ValueError, match="unknown setting"):
        SimConfig.preset("chaos")


def test_from_dict_rejects_unknown_and_validates():
    c = SimConfig.from_dict({"setting": "no_random", "human_num": 10, "max_human_num": 20})
    assert c.setting == "no_random" and c.human_num == 10 and not c.randomize_attributes
    with pytest.raises(ValueError, match=r"unknown SimConfig keys: \['bogus'\]"):
        SimConfig.from_dict({"bogus": 1})
    with pytest.raises(ValueError, match="max_human_num"):
        SimConfig.from_dict({"human_num": 21})
    with pytest.raises(ValueError, match="needs compute_truth"):
        SimConfig(danger_zone="future")
    with pytest.raises(ValueError, match="predictor"):
        SimConfig(predictor="gst")
    with pytest.raises(TypeError):
        SimConfig.from_dict([("human_num", 3)])
    c2 = SimConfig.from_dict(SimConfig(human_num=7).to_dict())
    assert c2 == SimConfig(human_num=7)
