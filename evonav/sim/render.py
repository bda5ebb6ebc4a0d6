"""Pictures and animations of one episode, drawn from an :class:`EpisodeRecord` with matplotlib.

Everything is drawn on figures attached to the Agg canvas directly (no pyplot, no GUI backend,
no global figure state), so it runs headless and in worker processes.

* :func:`render_frame` -- one state: robot (disc, radius to scale) and its goal, the sensing
  range, humans as discs with their radii (visible ones coloured, unseen ones grey), the
  policy's predicted positions, intrusions highlighted (humans whose true future comes closer
  than 0.6 m to the robot, with those future positions marked), trails of recent positions.
* :func:`animate` -- the whole episode as a GIF (Pillow) and, when ffmpeg is installed, an MP4.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Literal

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection, PatchCollection
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from evonav.sim.metrics import INTRUSION_DIST
from evonav.sim.record import EpisodeRecord

#: A human moving farther than this in one step was replaced (respawn): trails break there (m).
TRAIL_JUMP = 1.0

ROBOT_COLOR = "#1f77b4"
HUMAN_COLOR = "#ff9f1c"
HIDDEN_COLOR = "#b0b0b0"
INTRUDE_COLOR = "#d62728"
GOAL_COLOR = "#2ca02c"
_EDGES = np.array([(0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 1.0)])


def new_axes(size_in: float = 6.0, dpi: int = 100) -> Axes:
    """A fresh Agg-backed figure with one square axes."""
    fig = Figure(figsize=(size_in, size_in), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig.add_subplot(1, 1, 1)


def episode_extent(record: EpisodeRecord, margin: float = 1.0, min_half: float = 7.0) -> float:
    """Half-width (m) of a square view centred at the origin that holds the whole episode."""
    pts = [np.abs(np.asarray(record.robot_pos)).max(), np.abs(np.asarray(record.robot_goal)).max()]
    hp = np.asarray(record.human_pos)
    if hp.size:
        pts.append(np.abs(hp).max())
    return float(max(min_half, max(pts) + margin))


def _intruders(record: EpisodeRecord, t: int, intrusion_dist: float) -> tuple[np.ndarray, np.ndarray]:
    """(H,) bool intruding humans and (H, K) bool intruding future positions at state t."""
    H = record.num_humans
    if record.truth_future is None or H == 0:
        return np.zeros(H, bool), np.zeros((H, 0), bool)
    tf = np.asarray(record.truth_future[t], dtype=float)  # (H, K, 2)
    d = np.linalg.norm(tf - np.asarray(record.robot_pos[t], dtype=float), axis=-1)
    close = d < intrusion_dist
    return close.any(axis=1), close


def _trail_segments(xy: np.ndarray) -> np.ndarray:
    """Consecutive segments of a (n, 2) polyline, dropping respawn jumps: (m, 2, 2)."""
    if len(xy) < 2:
        return np.zeros((0, 2, 2))
    seg = np.stack([xy[:-1], xy[1:]], axis=1)
    keep = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1) <= TRAIL_JUMP
    return seg[keep]


def render_frame(record: EpisodeRecord, t: int, ax: Axes | None = None, *, trail: int = 8,
                 show_pred: bool = True, show_truth: bool = False, show_human_goals: bool = False,
                 label_humans: bool = True, intrusion_dist: float = INTRUSION_DIST,
                 half_width: float | None = None, title: str | None = None) -> Axes:
    """Draw state ``t`` (0..T) of ``record`` on ``ax`` (a new Agg figure when None).

    Repeated calls on the same axes for the same record only replace the moving parts (fast
    animation); any other axes content is cleared first.

    Args:
        record: the episode.
        t: state index, 0 = reset, T = final state; negative values count from the end.
        ax: axes to draw on.
        trail: number of past steps shown as trails (0 = none).
        show_pred: draw ``record.pred[t]`` (the policy's predictions) for visible humans.
        show_truth: also draw every human's true future ``record.truth_future[t]``.
        show_human_goals: mark each human's goal.
        label_humans: write each human's index on its disc.
        intrusion_dist: centre distance (m) under which a true future position is an intrusion.
        half_width: half-width of the square view (m); default fits the whole episode.
        title: overrides the default title (policy, setting, seed, time, outcome on the last frame).

    Returns:
        The axes drawn on.
    """
    T = record.num_steps
    if not -(T + 1) <= t <= T:
        raise IndexError(f"state index {t} outside 0..{T}")
    t = t % (T + 1)
    if ax is None:
        ax = new_axes()
    hw = episode_extent(record) if half_width is None else float(half_width)
    key = (id(record), record.seed, record.policy, T, hw)
    state = getattr(ax, "_evonav_frame", None)
    if state is None or state["key"] != key:
        ax.clear()
        _draw_static(ax, record, hw)
        state = {"key": key, "dyn": []}
        ax._evonav_frame = state
    else:
        for artist in state["dyn"]:
            artist.remove()
    dyn: list = []
    state["dyn"] = dyn

    rp = np.asarray(record.robot_pos, dtype=float)
    hp = np.asarray(record.human_pos[t], dtype=float)
    hr = np.asarray(record.human_radius[t], dtype=float)
    vis = np.asarray(record.visible[t], dtype=bool)
    H = hp.shape[0]
    intr_h, intr_k = _intruders(record, t, intrusion_dist)
    t0 = max(0, t - trail)

    # the robot's whole path so far (faint), then recent trails
    if t > 0:
        dyn += ax.plot(rp[:t + 1, 0], rp[:t + 1, 1], color=ROBOT_COLOR, lw=0.6, alpha=0.3)
    if trail > 0 and t > 0:
        segs = [_trail_segments(np.asarray(record.human_pos[t0:t + 1, h], float)) for h in range(H)]
        segs = [s for s in segs if len(s)]
        if segs:
            dyn.append(ax.add_collection(LineCollection(np.concatenate(segs), colors=HUMAN_COLOR,
                                                        lw=0.8, alpha=0.5), autolim=False))
        dyn += ax.plot(rp[t0:t + 1, 0], rp[t0:t + 1, 1], color=ROBOT_COLOR, lw=1.2, alpha=0.7)

    # sensing range: surface to surface, so the circle is where the robot's range reaches; a
    # human is seen when its disc touches it
    dyn.append(ax.add_patch(Circle(rp[t], record.sensing_range + record.robot_radius, fill=False,
                                   ec=ROBOT_COLOR, lw=0.8, ls="--", alpha=0.6)))

    # humans: one collection (intruders red, visible orange, unseen grey)
    if H:
        fc = np.where(intr_h, 2, np.where(vis, 1, 0))
        palette = np.array([to_rgba(HIDDEN_COLOR, 0.85), to_rgba(HUMAN_COLOR, 0.85),
                            to_rgba(INTRUDE_COLOR, 0.85)])
        discs = PatchCollection([Circle(hp[h], hr[h]) for h in range(H)], facecolors=palette[fc],
                                edgecolors=_EDGES[fc],
                                linewidths=np.choose(fc, [0.0, 0.6, 1.5]), zorder=3)
        discs.set_gid("humans")
        dyn.append(ax.add_collection(discs, autolim=False))
        if label_humans:
            dyn += [ax.text(hp[h, 0], hp[h, 1], str(h), ha="center", va="center", fontsize=6,
                            zorder=4) for h in range(H)]
    if show_human_goals and H:
        hg = np.asarray(record.human_goal[t], dtype=float)
        dyn += ax.plot(hg[:, 0], hg[:, 1], "x", color=HUMAN_COLOR, ms=4, alpha=0.6, ls="none")
    if show_pred and H and np.asarray(record.pred).size and vis.any():
        pr = np.asarray(record.pred[t], dtype=float)[vis]  # (n, K, 2)
        K = pr.shape[1]
        alpha = np.repeat(0.9 * (1 - np.arange(K) / (K + 1)), pr.shape[0]).reshape(K, -1).T
        colors = np.tile(to_rgba(HUMAN_COLOR), (pr.shape[0] * K, 1))
        colors[:, 3] = alpha.ravel()
        dyn.append(ax.scatter(pr[..., 0].ravel(), pr[..., 1].ravel(), s=8, c=colors, zorder=2,
                              linewidths=0))
    if record.truth_future is not None and H:
        tf = np.asarray(record.truth_future[t], dtype=float)
        if show_truth:
            dyn.append(ax.scatter(tf[..., 0].ravel(), tf[..., 1].ravel(), s=6, marker=".",
                                  color="black", alpha=0.4, zorder=2))
        if intr_k.size and intr_k.any():
            dyn.append(ax.scatter(tf[intr_k][:, 0], tf[intr_k][:, 1], s=22, marker="x",
                                  color=INTRUDE_COLOR, zorder=6))

    # robot
    r_fc = INTRUDE_COLOR if (t == T and record.outcome == "collision") else ROBOT_COLOR
    robot = Circle(rp[t], record.robot_radius, fc=r_fc, ec="black", lw=1.0, zorder=5)
    robot.set_gid("robot")
    dyn.append(ax.add_patch(robot))
    v = np.asarray(record.robot_vel[t], dtype=float)
    if np.linalg.norm(v) > 1e-9:
        dyn.append(ax.arrow(rp[t, 0], rp[t, 1], v[0] * 0.6, v[1] * 0.6, width=0.03,
                            color="black", zorder=6, length_includes_head=True))

    if title is None:
        title = f"{record.policy or 'policy'} | {record.setting} | seed {record.seed} | " \
                f"t = {t * record.dt:.2f} s"
        if t == T:
            title += f" | {record.outcome}"
        if intr_h.any():
            title += " | intrusion"
    ax.set_title(title, fontsize=9)
    return ax


def _draw_static(ax: Axes, record: EpisodeRecord, hw: float) -> None:
    """Axes limits, labels, grid, and the robot goal with its threshold circle."""
    ax.set_xlim(-hw, hw)
    ax.set_ylim(-hw, hw)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, lw=0.3, alpha=0.5)
    g = np.asarray(record.robot_goal, dtype=float)
    ax.plot(g[0], g[1], marker="*", ms=14, color=GOAL_COLOR, zorder=5, ls="none")
    goal = Circle(g, record.goal_threshold, fill=False, ec=GOAL_COLOR, lw=0.8, ls=":")
    goal.set_gid("goal")
    ax.add_patch(goal)


def save_frame(record: EpisodeRecord, t: int, path: str | os.PathLike, *, dpi: int = 100,
               **kwargs) -> Path:
    """Render state ``t`` to an image file (format from the suffix, e.g. ``.png``)."""
    ax = render_frame(record, t, **kwargs)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ax.figure.savefig(path, dpi=dpi, bbox_inches="tight")
    return path


def ffmpeg_available() -> bool:
    """True when an ``ffmpeg`` executable is on PATH (needed for MP4)."""
    return shutil.which("ffmpeg") is not None


def frame_indices(record: EpisodeRecord, stride: int = 1) -> list[int]:
    """States drawn by :func:`animate`: ``0, stride, 2*stride, ...`` plus always the last one."""
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    idx = list(range(0, record.num_steps + 1, stride))
    if idx[-1] != record.num_steps:
        idx.append(record.num_steps)
    return idx


def animate(record: EpisodeRecord, path: str | os.PathLike, fps: float = 8.0, *,
            stride: int = 1, dpi: int = 80, size_in: float = 6.0,
            mp4: bool | Literal["auto"] = "auto", **frame_kwargs) -> list[Path]:
    """Write the episode as an animated GIF at ``path`` (suffix ``.gif``).

    Args:
        record: the episode.
        path: GIF file to write (parents created).
        fps: frames per second (``1/dt = 4`` plays in real time).
        stride: draw every ``stride``-th state (the final state is always drawn).
        dpi, size_in: image resolution (pixels = dpi * size_in).
        mp4: also write ``path.with_suffix('.mp4')``: True = required (RuntimeError without
            ffmpeg), "auto" = when ffmpeg exists, False = never.
        frame_kwargs: passed to :func:`render_frame`.

    Returns:
        The files written (GIF first).
    """
    from matplotlib.animation import FFMpegWriter, PillowWriter

    path = Path(path)
    if path.suffix.lower() != ".gif":
        raise ValueError(f"animate writes a .gif (and optionally an .mp4 next to it), got {path}")
    if fps <= 0:
        raise ValueError(f"fps must be positive, got {fps}")
    want_mp4 = ffmpeg_available() if mp4 == "auto" else bool(mp4)
    if want_mp4 and not ffmpeg_available():
        raise RuntimeError("mp4=True but no ffmpeg on PATH; install ffmpeg or pass mp4=False")
    path.parent.mkdir(parents=True, exist_ok=True)
    frames = frame_indices(record, stride)
    hw = frame_kwargs.pop("half_width", None) or episode_extent(record)
    ax = new_axes(size_in=size_in, dpi=dpi)
    fig = ax.figure
    writers = [(PillowWriter(fps=fps), path)]
    if want_mp4:
        writers.append((FFMpegWriter(fps=fps), path.with_suffix(".mp4")))
    written = []
    for writer, out in writers:
        tmp = out.with_name(out.stem + ".partial" + out.suffix)
        with writer.saving(fig, str(tmp), dpi):
            for t in frames:
                render_frame(record, t, ax, half_width=hw, **frame_kwargs)
                writer.grab_frame()
        os.replace(tmp, out)
        written.append(out)
    return written
