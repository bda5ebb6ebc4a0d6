"""Episodes as the reward runtime sees them: the fields of an :class:`EpisodeRecord` that the
state interface needs, packed once, and the per-frame ``(inst, traj)`` views built from them.

Only what ``compute_reward`` may see is packed: the humans' goals, their true future
(``truth_future``) and the env's own rewards stay behind, so no candidate can read them.
"""

from __future__ import annotations

import uuid
from dataclasses import dataclass
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, Iterator, Mapping, Sequence

import numpy as np

from evonav.rewards.interface import make_inst, make_traj

if TYPE_CHECKING:  # the sandbox worker must not import the simulator package (numba, slow)
    from evonav.sim.record import EpisodeRecord

#: Scalar constants copied from an EpisodeRecord (units as in the record: m, s, m/s).
SCALAR_FIELDS: tuple[str, ...] = (
    "robot_radius", "v_max", "goal_threshold", "dt", "time_limit", "sensing_range",
)
#: Array fields copied from an EpisodeRecord.
ARRAY_FIELDS: tuple[str, ...] = (
    "robot_start", "robot_goal", "robot_pos", "robot_vel", "human_pos", "human_vel",
    "human_radius", "visible", "pred",
)

Episode = dict[str, Any]
"""One packed episode: :data:`SCALAR_FIELDS` as floats, :data:`ARRAY_FIELDS` as arrays."""


def _shape_error(name: str, expected: str, got: tuple[int, ...]) -> ValueError:
    return ValueError(f"EpisodeRecord.{name} must have shape {expected}, got {got}")


def is_record(obj: Any) -> bool:
    """Duck-typed test for one :class:`EpisodeRecord` (has ``robot_pos`` and ``human_pos``)."""
    return hasattr(obj, "robot_pos") and hasattr(obj, "human_pos")


def episode_arrays(record: "EpisodeRecord | Mapping[str, Any]") -> Episode:
    """Pack and check the interface fields of one record.

    Args:
        record: an :class:`EpisodeRecord` (or a mapping with the same field names).

    Returns:
        A dict with float scalars and float64 / bool arrays (copies, C-contiguous):
        ``robot_pos`` (T+1, 2), ``robot_vel`` (T+1, 2), ``human_pos`` / ``human_vel``
        (T+1, H, 2), ``human_radius`` (T+1, H), ``visible`` (T+1, H), ``pred`` (T+1, H, K, 2),
        ``robot_start`` / ``robot_goal`` (2,).

    Raises:
        ValueError: a missing field, a wrong shape or T < 1, naming the field.
    """
    get = record.get if isinstance(record, Mapping) else (lambda k: getattr(record, k, None))
    ep: Episode = {}
    for k in SCALAR_FIELDS:
        v = get(k)
        if v is None:
            raise ValueError(f"EpisodeRecord lacks field '{k}'")
        ep[k] = float(v)
    for k in ARRAY_FIELDS:
        v = get(k)
        if v is None:
            raise ValueError(f"EpisodeRecord lacks field '{k}'")
        dtype = bool if k == "visible" else np.float64
        ep[k] = np.ascontiguousarray(np.asarray(v, dtype=dtype))
    rp = ep["robot_pos"]
    if rp.ndim != 2 or rp.shape[1] != 2 or rp.shape[0] < 2:
        raise ValueError(f"EpisodeRecord.robot_pos must have shape (T+1, 2) with T >= 1, got "
                         f"{rp.shape}")
    n = rp.shape[0]
    hp = ep["human_pos"]
    if hp.ndim != 3 or hp.shape[0] != n or hp.shape[2] != 2:
        raise _shape_error("human_pos", f"({n}, H, 2)", hp.shape)
    h = hp.shape[1]
    expect = {
        "robot_start": (2,), "robot_goal": (2,), "robot_vel": (n, 2), "human_vel": (n, h, 2),
        "human_radius": (n, h), "visible": (n, h),
    }
    for k, shp in expect.items():
        if ep[k].shape != shp:
            raise _shape_error(k, str(shp), ep[k].shape)
    pr = ep["pred"]
    if pr.ndim != 4 or pr.shape[:2] != (n, h) or pr.shape[3] != 2:
        raise _shape_error("pred", f"({n}, {h}, K, 2)", pr.shape)
    return ep


def freeze_episode(ep: Episode) -> Episode:
    """Make every array of a packed episode immutable (backed by ``bytes``).

    NumPy refuses to make such arrays writeable again, so no candidate, whatever attribute it
    reaches, can change the data other frames or other candidates read.
    """
    out: Episode = {}
    for k, v in ep.items():
        if isinstance(v, np.ndarray):
            out[k] = np.frombuffer(v.tobytes(), dtype=v.dtype).reshape(v.shape)
        else:
            out[k] = v
    return out


def num_steps(ep: Episode) -> int:
    """T, the number of actions (= reward calls) in a packed episode."""
    return int(ep["robot_pos"].shape[0] - 1)


def frame(ep: Episode, t: int) -> tuple[Mapping[str, Any], np.ndarray]:
    """The ``(inst, traj)`` pair for step ``t`` (1..T) of a packed episode.

    Every array is a fresh copy of the past and present only (steps 0..t), marked read-only:
    no array's ``base`` reaches the rest of the episode, so even code that got hold of a base
    could not read the future. Follows the interface's timing convention: the state after the
    ``t``-th action.
    """
    c = _frozen_copy
    vel, hvel, vis, pred = (c(ep["robot_vel"][t]), c(ep["human_vel"][t]), c(ep["visible"][t]),
                            c(ep["pred"][t]))
    start, goal = ep["robot_start"], ep["robot_goal"]  # whole (2,) arrays: no other step inside
    if start.flags.writeable:
        start, goal = c(start), c(goal)
    return (
        make_inst(
            robot_start=start, robot_goal=goal,
            robot_radius=ep["robot_radius"], v_max=ep["v_max"],
            goal_threshold=ep["goal_threshold"], dt=ep["dt"], step=t,
            time_limit=ep["time_limit"], sensing_range=ep["sensing_range"],
            robot_velocity=vel, human_trajectories=c(ep["human_pos"][: t + 1]),
            human_velocities=hvel, human_radii_history=c(ep["human_radius"][: t + 1]),
            human_visible=vis, human_predictions=pred,
        ),
        make_traj(c(ep["robot_pos"][: t + 1])),
    )


#: Per-step fields of a packed episode (row t belongs to step t).
STEP_FIELDS: tuple[str, ...] = ("robot_pos", "robot_vel", "human_pos", "human_vel",
                                "human_radius", "visible", "pred")


def frames(ep: Episode) -> Iterator[tuple[int, Mapping[str, Any], np.ndarray]]:
    """``(t, inst, traj)`` for t = 1..T in order: the same states as :func:`frame`, cheaper.

    Each per-step field is copied row by row into a private buffer as the episode advances, and
    the frame's arrays are read-only views of those buffers: at step t a buffer holds steps
    0..t and zeros after, so no array's ``base`` reaches the future.
    """
    bufs = {k: np.zeros_like(ep[k]) for k in STEP_FIELDS}
    views = {}
    for k, b in bufs.items():
        b[0] = ep[k][0]
        v = b.view()
        v.flags.writeable = False
        views[k] = v
    start, goal = ep["robot_start"], ep["robot_goal"]
    if start.flags.writeable:
        start, goal = _frozen_copy(start), _frozen_copy(goal)
    src = [(bufs[k], ep[k]) for k in STEP_FIELDS]
    rp, rv, hp, hv, hr, vis, pr = (views[k] for k in STEP_FIELDS)
    radius, vmax, thr = float(ep["robot_radius"]), float(ep["v_max"]), float(ep["goal_threshold"])
    dt, limit, sens = float(ep["dt"]), float(ep["time_limit"]), float(ep["sensing_range"])
    for t in range(1, num_steps(ep) + 1):
        for b, a in src:
            b[t] = a[t]
        # the same mapping as interface.make_inst (same keys, same order; checked by the tests),
        # built directly: every array here is already a read-only view
        yield t, MappingProxyType({
            "robot_start": start, "robot_goal": goal, "robot_radius": radius, "v_max": vmax,
            "goal_threshold": thr, "dt": dt, "step": t, "time": float(t) * dt,
            "time_limit": limit, "sensing_range": sens, "robot_velocity": rv[t],
            "human_positions": hp[t], "human_velocities": hv[t], "human_radii": hr[t],
            "human_visible": vis[t], "human_trajectories": hp[: t + 1],
            "human_radii_history": hr[: t + 1], "human_predictions": pr[t],
        }), rp[: t + 1]


def _frozen_copy(a: np.ndarray) -> np.ndarray:
    """A read-only copy that owns its memory (``base`` is None)."""
    out = a.copy()
    out.flags.writeable = False
    return out


def private_copy(inst: Mapping[str, Any], traj: np.ndarray) -> tuple[Mapping[str, Any], np.ndarray]:
    """``(inst, traj)`` rebuilt from copies: what a candidate gets inside RL training, so that
    no array it sees shares memory with the simulator's (writeable) state."""
    fields = {k: inst[k] for k in ("robot_start", "robot_goal", "robot_radius", "v_max",
                                   "goal_threshold", "dt", "step", "time_limit", "sensing_range",
                                   "robot_velocity", "human_trajectories", "human_velocities",
                                   "human_visible", "human_radii_history", "human_predictions")}
    return make_inst(**fields, copy=True), make_traj(traj, copy=True)


@dataclass(frozen=True, eq=False)
class EpisodeBatch:
    """Episodes packed once for evaluation, reusable across candidates.

    Pass the same batch to :meth:`SandboxPool.evaluate` for every candidate: each worker
    receives it once (keyed by :attr:`key`) and keeps it.

    Attributes:
        episodes: packed episodes (see :func:`episode_arrays`).
        key: unique id of this batch (workers cache batches by it).
    """

    episodes: tuple[Episode, ...]
    key: str

    @classmethod
    def from_records(cls, records: "Sequence[EpisodeRecord | Mapping[str, Any]]") -> "EpisodeBatch":
        """Pack records (checked; a bad record raises ``ValueError`` naming its index)."""
        if is_record(records):
            records = [records]  # type: ignore[list-item]
        eps = []
        for i, r in enumerate(records):
            try:
                eps.append(episode_arrays(r))
            except ValueError as e:
                raise ValueError(f"episode {i}: {e}") from None
        return cls(episodes=tuple(eps), key=uuid.uuid4().hex)

    def __len__(self) -> int:
        return len(self.episodes)

    @property
    def steps(self) -> list[int]:
        """T of each episode."""
        return [num_steps(e) for e in self.episodes]

    @property
    def total_steps(self) -> int:
        """Total number of reward calls one evaluation makes."""
        return int(sum(self.steps))

    @property
    def nbytes(self) -> int:
        """Bytes of array data held."""
        return int(sum(v.nbytes for e in self.episodes for v in e.values()
                       if isinstance(v, np.ndarray)))
