"""Rendering: a frame becomes a PNG, an episode becomes a GIF with one frame per drawn state."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.patches import Circle
from metrics_helpers import episode_a, episode_b
from PIL import Image

from evonav.sim import render as R


def test_frame_draws_agents_to_scale_and_highlights_intrusions(tmp_path):
    rec = episode_a()  # state 3: human 0's 2nd true future position is 0.2 m from the robot
    assert "intrusion" not in R.render_frame(rec, 2).get_title()  # 0.65 m: no intrusion
    ax = R.render_frame(rec, 3)
    circles = {p.get_gid(): p for p in ax.patches if isinstance(p, Circle)}
    assert circles["robot"].get_radius() == pytest.approx(0.3)
    assert np.allclose(circles["robot"].center, (6, 8))
    assert circles["goal"].get_radius() == pytest.approx(0.3)
    sensing = [p for p in ax.patches if isinstance(p, Circle) and p.get_gid() is None]
    assert [round(c.get_radius(), 3) for c in sensing] == [5.3]  # 5 m surface range + robot r
    (humans,) = [c for c in ax.collections if c.get_gid() == "humans"]
    ext = [p.get_extents() for p in humans.get_paths()]
    assert [(e.x0 + e.x1) / 2 for e in ext] == pytest.approx([6, 100])
    assert [(e.x1 - e.x0) / 2 for e in ext] == pytest.approx([0.3, 0.3], abs=1e-6)
    red = np.isclose(humans.get_facecolors()[:, :3], (214 / 255, 39 / 255, 40 / 255)).all(axis=1)
    assert red.tolist() == [True, False]  # human 0 intrudes, human 1 does not
    assert "intrusion" in ax.get_title()
    out = R.save_frame(rec, -1, tmp_path / "sub" / "f.png")
    img = Image.open(out)
    assert img.format == "PNG" and img.size[0] > 100
    assert "success" in R.render_frame(rec, -1).get_title()


def test_redrawing_replaces_the_moving_parts():
    rec = episode_a()
    ax = R.render_frame(rec, 3)
    n = (len(ax.patches), len(ax.collections), len(ax.lines), len(ax.texts))
    R.render_frame(rec, 1, ax)
    R.render_frame(rec, 3, ax)
    assert (len(ax.patches), len(ax.collections), len(ax.lines), len(ax.texts)) == n
    other = episode_b()
    R.render_frame(other, 0, ax)  # a different record clears the axes
    assert [p.get_gid() for p in ax.patches].count("goal") == 1


def test_frame_index_checked():
    with pytest.raises(IndexError):
        R.render_frame(episode_b(), 3)


def test_gif_has_one_frame_per_state(tmp_path):
    rec = episode_a()  # T = 4 -> states 0..4
    files = R.animate(rec, tmp_path / "a.gif", fps=4, dpi=40, mp4=False)
    assert files == [tmp_path / "a.gif"]
    img = Image.open(files[0])
    assert img.n_frames == 5
    assert not list(tmp_path.glob("*.partial*"))
    # stride keeps the last state
    assert R.frame_indices(rec, stride=3) == [0, 3, 4]
    files = R.animate(rec, tmp_path / "b.gif", fps=4, stride=3, dpi=40, mp4=False)
    assert Image.open(files[0]).n_frames == 3


def test_animate_rejects_bad_arguments(tmp_path):
    rec = episode_b()
    with pytest.raises(ValueError, match=".gif"):
        R.animate(rec, tmp_path / "x.png")
    with pytest.raises(ValueError, match="fps"):
        R.animate(rec, tmp_path / "x.gif", fps=0)
    if not R.ffmpeg_available():
        with pytest.raises(RuntimeError, match="ffmpeg"):
            R.animate(rec, tmp_path / "x.gif", mp4=True)
    assert not (tmp_path / "x.gif").exists()
