"""What callers read from a :class:`evonav.sim.world.World`: the CrowdNav++ observation, the
reward interface's ``inst`` / ``traj`` views, the per-step rewards of recorded envs and the
finished episode as an :class:`~evonav.sim.record.EpisodeRecord`.

:class:`WorldReadout` is the world's read side (a base class of ``World``); it only reads the
state the world keeps (shapes as in :class:`~evonav.sim.world.World`) and writes nothing but the
reward history and the observation buffers it is given.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from .state import make_inst, make_traj

from .record import OUTCOME_NAMES, RUNNING, EpisodeRecord
from .world_kernels import _build_obs


class WorldReadout:
    """Read-side methods of :class:`~evonav.sim.world.World` (observations, reward-interface
    views, episode records); see ``World`` for the state they read."""

    @property
    def done(self) -> np.ndarray:
        """(B,) bool: the episode in this env has ended (outcome != running)."""
        return self.outcome != RUNNING

    def observe(self, env_ids: Sequence[int] | np.ndarray | None = None,
                out: Mapping[str, np.ndarray] | None = None) -> dict[str, np.ndarray]:
        """The CrowdNav++ observation of ``env_ids`` (default all), float32 arrays:
        robot_node (n, 7), temporal_edges (n, 2), spatial_edges (n, H_max, 2(K+1)),
        visible_masks (n, H_max), detected_human_num (n, 1)."""
        cfg = self.config
        ids = (np.arange(self.num_envs, dtype=np.int64) if env_ids is None
               else np.asarray(env_ids, dtype=np.int64).reshape(-1))
        n = ids.size
        hm = cfg.max_human_num
        if out is None:
            out = {
                "robot_node": np.empty((n, 7), np.float32),
                "temporal_edges": np.empty((n, 2), np.float32),
                "spatial_edges": np.empty((n, hm, 2 * (self.k + 1)), np.float32),
                "visible_masks": np.empty((n, hm), np.float32),
                "detected_human_num": np.empty((n, 1), np.float32),
            }
        _build_obs(ids, self.robot_pos, self.robot_vel, self.robot_goal, float(cfg.robot_radius),
                   float(cfg.robot_v_pref), float(cfg.robot_theta), self.human_pos, self.visible,
                   self.pred, float(cfg.pad_value), out["robot_node"], out["temporal_edges"],
                   out["spatial_edges"], out["visible_masks"], out["detected_human_num"])
        return dict(out)

    def inst(self, env_id: int, copy: bool = False) -> Mapping[str, Any]:
        """The reward interface's ``inst`` for env ``env_id`` now: read-only views, valid until
        the next step, or with ``copy=True`` read-only copies that share no memory with the
        world. See :mod:`evonav.rewards.interface`."""
        b = int(env_id)
        cfg = self.config
        t = int(self.t[b])
        return make_inst(
            robot_start=self.robot_start[b], robot_goal=self.robot_goal[b],
            robot_radius=cfg.robot_radius, v_max=cfg.robot_v_pref,
            goal_threshold=cfg.goal_threshold, dt=cfg.dt, step=t, time_limit=cfg.time_limit,
            sensing_range=cfg.sensing_range, robot_velocity=self.robot_vel[b],
            human_trajectories=self.hist_human_pos[b, : t + 1],
            human_velocities=self.human_vel[b],
            human_radii_history=self.hist_human_radius[b, : t + 1],
            human_visible=self.visible[b], human_predictions=self.pred[b], copy=copy)

    def traj(self, env_id: int, copy: bool = False) -> np.ndarray:
        """Robot positions from reset to now, (t+1, 2): a read-only view (``copy=True``: a
        read-only copy)."""
        b = int(env_id)
        return make_traj(self.hist_robot_pos[b, : int(self.t[b]) + 1], copy=copy)

    def set_rewards(self, rewards: np.ndarray) -> None:
        """Store the rewards of the step just taken (row t) for recorded envs."""
        if self.record:
            ids = np.nonzero(self.active)[0]
            self.hist_reward[ids, self.t[ids]] = np.asarray(rewards, dtype=np.float64)[ids]

    def episode_record(self, env_id: int, policy: str = "",
                       info: Mapping[str, Any] | None = None) -> EpisodeRecord:
        """The finished (or current) episode of env ``env_id`` as an :class:`EpisodeRecord`
        (copies). Needs ``record=True``."""
        if not self.record:
            raise RuntimeError("World was created with record=False; no episode histories kept")
        b = int(env_id)
        cfg = self.config
        n = int(self.t[b]) + 1
        code = int(self.outcome[b])
        extra = {"num_respawns": int(self.num_respawns[b]),
                 "num_goal_changes": int(self.num_goal_changes[b]),
                 "timeout_time": cfg.time_limit - cfg.timeout_margin,
                 "predictor": cfg.predictor, "const_vel_lag": cfg.const_vel_lag}
        if info:
            extra.update(info)
        return EpisodeRecord(
            seed=int(self.seeds[b]), setting=cfg.setting, dt=cfg.dt,
            robot_radius=cfg.robot_radius, goal_threshold=cfg.goal_threshold,
            v_max=cfg.robot_v_pref, sensing_range=cfg.sensing_range, time_limit=cfg.time_limit,
            robot_start=self.robot_start[b].copy(), robot_goal=self.robot_goal[b].copy(),
            robot_pos=self.hist_robot_pos[b, :n].copy(), robot_vel=self.hist_robot_vel[b, :n].copy(),
            human_pos=self.hist_human_pos[b, :n].copy(), human_vel=self.hist_human_vel[b, :n].copy(),
            human_radius=self.hist_human_radius[b, :n].copy(),
            human_goal=self.hist_human_goal[b, :n].copy(), visible=self.hist_visible[b, :n].copy(),
            pred=self.hist_pred[b, :n].copy(),
            truth_future=None if self.hist_truth is None else self.hist_truth[b, :n].copy(),
            rewards=self.hist_reward[b, :n].copy(),
            outcome=OUTCOME_NAMES.get(code, "running"), policy=policy, info=extra)
