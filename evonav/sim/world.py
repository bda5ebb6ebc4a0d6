"""The batched crowd-navigation world: B independent episodes stepped together.

State lives in arrays with a leading env axis (B envs, H humans, K prediction steps); the per-step
physics, visibility, predictions and bookkeeping run in numba kernels, the rare random events
(goal changes every 20 steps, respawns) in per-env Python on that env's own random stream
(:mod:`evonav.sim.scenarios`). Time index t counts actions taken: row 0 of every history is the
state at reset, row t the state after the t-th action.

One step (:meth:`World.step`), for every active env:
1. the action is clipped by norm to v_pref;
2. every human's new velocity comes from ORCA on the current state (reused from the truth rollout
   of the previous step when one was computed: same inputs, same result);
3. robot and humans move, ``p += v dt``; t += 1;
4. random goal changes (every ``goal_change_every`` steps), then end-goal respawns;
5. termination on the new state, in CrowdNav++'s order: timeout, collision, success;
6. visibility, closest surface distance, constant-velocity (or truth) predictions, optional truth
   rollout (the previous step's rollout advanced by one ORCA step where that gives the same
   numbers, see ``World._truth_rollout``); history rows t are written.
The reward is not part of the world: :mod:`evonav.sim.rewards` evaluates it afterwards on the
same (post-action) state.

Parts: the numba kernels of the step and the observation are in :mod:`evonav.sim.world_kernels`,
the read side (observation, reward-interface views, episode records) in
:mod:`evonav.sim.world_readout` (:class:`~evonav.sim.world_readout.WorldReadout`, a base class of
:class:`World`); the outcome codes in :mod:`evonav.sim.record`. Their names stay importable from
here.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .config import SimConfig
from .orca import orca_rollout_advance, orca_rollout_batch, orca_step_batch
from .record import COLLISION, RUNNING, SUCCESS, TIMEOUT
from .record import OUTCOME_NAMES  # noqa: F401 - importable from here (the old path)
from .scenarios import EpisodeStream, goal_changes, initial_scene, sample_human
from .world_kernels import _build_obs  # noqa: F401 - importable from here (the old path)
from .world_kernels import _goal_reached, _move, _observe_state
from .world_readout import WorldReadout


class _PolicyRngs:
    """``world.policy_rngs[i]``: the lazily created per-episode policy generator of env i."""

    def __init__(self, world: "World") -> None:
        self._world = world

    def __getitem__(self, env_id: int) -> np.random.Generator:
        return self._world.policy_rng(env_id)

    def __len__(self) -> int:
        return self._world.num_envs


class World(WorldReadout):
    """B crowd-navigation episodes in lock step (no reward, no auto-reset: see the env). The
    read side (``done``, ``observe``, ``inst``, ``traj``, ``set_rewards``, ``episode_record``)
    comes from :class:`~evonav.sim.world_readout.WorldReadout`.

    Args:
        config: the :class:`SimConfig`.
        num_envs: B.
        record: keep the full histories needed for :class:`EpisodeRecord` (velocities, goals,
            visibility, predictions, truth, rewards); positions and radii are always kept.

    Public state (read-only for callers; shapes with B envs, H humans, K steps):
        robot_pos, robot_vel, robot_goal, robot_start (B, 2); human_pos, human_vel, human_goal
        (B, H, 2); human_radius, human_v_pref, human_neighbor_dist (B, H); visible (B, H) bool;
        dmin (B,) closest surface distance; pred (B, H, K, 2) the policy's predictions;
        truth (B, H, K, 2) true future (when computed); t (B,) steps taken; outcome (B,) codes;
        seeds (B,); active (B,) envs that are stepped. ``policy_rng(i)`` (also ``policy_rngs[i]``) per-episode generator.
    """

    #: Advance a truth rollout by one step where that gives the same numbers as recomputing it
    #: (see :meth:`_truth_rollout`); False = recompute every step (reference, for benchmarks).
    advance_truth: bool = True

    def __init__(self, config: SimConfig, num_envs: int, record: bool = False) -> None:
        if not isinstance(config, SimConfig):
            raise TypeError(f"config must be a SimConfig, got {type(config).__name__}")
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.config = config
        self.num_envs = b = int(num_envs)
        self.num_humans = h = config.human_num
        self.k = k = config.predict_steps
        self.record = bool(record)
        self.need_truth = bool(config.compute_truth or config.predictor == "truth")
        t_max = config.max_steps
        self.max_steps = t_max
        f = np.float64
        self.robot_pos = np.zeros((b, 2), f)
        self.robot_vel = np.zeros((b, 2), f)
        self.robot_goal = np.zeros((b, 2), f)
        self.robot_start = np.zeros((b, 2), f)
        self.human_pos = np.zeros((b, h, 2), f)
        self.human_vel = np.zeros((b, h, 2), f)
        self.human_goal = np.zeros((b, h, 2), f)
        self.human_radius = np.full((b, h), config.human_radius, f)
        self.human_v_pref = np.full((b, h), config.human_v_pref, f)
        self.human_neighbor_dist = np.full((b, h), config.orca_neighbor_dist, f)
        self._orca_radius = np.zeros((b, h), f)
        self._seen_radius = np.zeros((b, h, h), f)
        self._nd_shared = np.full(b, config.orca_neighbor_dist, f)
        self._nd_own = np.full((b, h), config.orca_neighbor_dist, f)
        self._pending = np.zeros((b, h), bool)
        self._any_pending = False
        self.visible = np.zeros((b, h), bool)
        self.num_visible = np.zeros(b, np.int64)
        self.dmin = np.full(b, np.inf)
        self.pred = np.zeros((b, h, k, 2), f)
        self.truth = np.zeros((b, h, k, 2), f) if self.need_truth else None
        # velocities of the truth rollout's steps, and which envs' rollout may be advanced by
        # one step instead of recomputed (see _truth_rollout)
        self._truth_vel = np.zeros((b, h, k, 2), f) if self.need_truth else None
        self._truth_ok = np.zeros(b, bool)
        self._belief_vel = np.zeros((b, h, 2), f)
        self._next_vel = np.zeros((b, h, 2), f)
        self._next_valid = np.zeros(b, bool)
        self._new_vel = np.zeros((b, h, 2), f)
        self._reached = np.zeros((b, h), bool)
        self.t = np.zeros(b, np.int64)
        self.outcome = np.zeros(b, np.int8)
        self.seeds = np.full(b, -1, np.int64)
        self.active = np.zeros(b, bool)
        self.num_respawns = np.zeros(b, np.int64)
        self.num_goal_changes = np.zeros(b, np.int64)
        self._rngs = [EpisodeStream() for _ in range(b)]
        self._policy_rngs: list[np.random.Generator | None] = [None] * b
        self.policy_rngs = _PolicyRngs(self)
        n = t_max + 1
        self.hist_robot_pos = np.zeros((b, n, 2), f)
        self.hist_human_pos = np.zeros((b, n, h, 2), f)
        self.hist_human_radius = np.zeros((b, n, h), f)
        if self.record:
            self.hist_robot_vel = np.zeros((b, n, 2), f)
            self.hist_human_vel = np.zeros((b, n, h, 2), f)
            self.hist_human_goal = np.zeros((b, n, h, 2), f)
            self.hist_visible = np.zeros((b, n, h), bool)
            self.hist_pred = np.zeros((b, n, h, k, 2), f)
            self.hist_truth = np.zeros((b, n, h, k, 2), f) if self.need_truth else None
            self.hist_reward = np.zeros((b, n), f)

    # ------------------------------------------------------------------ reset
    def reset(self, env_ids: Sequence[int] | np.ndarray, seeds: Sequence[int] | np.ndarray) -> None:
        """Start new episodes in envs ``env_ids`` with scenario ``seeds`` (same length)."""
        env_ids = np.asarray(env_ids, dtype=np.int64).reshape(-1)
        seeds = np.asarray(seeds, dtype=np.int64).reshape(-1)
        if env_ids.shape != seeds.shape:
            raise ValueError(f"{env_ids.size} env ids but {seeds.size} seeds")
        if env_ids.size and (env_ids.min() < 0 or env_ids.max() >= self.num_envs):
            raise IndexError(f"env ids must be in [0, {self.num_envs}), got {env_ids.tolist()}")
        cfg = self.config
        for b, seed in zip(env_ids.tolist(), seeds.tolist()):
            sc = initial_scene(self._rngs[b].seed(seed), cfg)
            self._policy_rngs[b] = None
            self.seeds[b] = seed
            self.robot_start[b] = sc.robot_start
            self.robot_pos[b] = sc.robot_start
            self.robot_goal[b] = sc.robot_goal
            self.robot_vel[b] = 0.0
            self.human_pos[b] = sc.pos
            self.human_goal[b] = sc.goal
            self.human_vel[b] = 0.0
            self.human_radius[b] = sc.radius
            self.human_v_pref[b] = sc.v_pref
            self._orca_radius[b] = sc.radius + cfg.orca_pad
            if cfg.randomize_attributes:
                self._nd_own[b] = sc.nd_draws
                self._nd_shared[b] = sc.nd_draws[-1]
            else:
                self._nd_own[b] = cfg.orca_neighbor_dist
                self._nd_shared[b] = cfg.orca_neighbor_dist
            self._pending[b] = True
            self._belief_vel[b] = 0.0
            self._next_valid[b] = False
            self._truth_ok[b] = False
            self.t[b] = 0
            self.outcome[b] = RUNNING
            self.active[b] = True
            self.num_respawns[b] = 0
            self.num_goal_changes[b] = 0
        self._any_pending = True
        mask = np.zeros(self.num_envs, bool)
        mask[env_ids] = True
        self._post(mask)
        if self.record:
            self.hist_reward[env_ids] = 0.0

    def policy_rng(self, env_id: int) -> np.random.Generator:
        """A generator for the robot policy's own randomness in env ``env_id`` (noise wrappers),
        seeded from the episode seed only (separate from the scenario stream)."""
        b = int(env_id)
        g = self._policy_rngs[b]
        if g is None:
            g = self._policy_rngs[b] = np.random.default_rng([int(self.seeds[b]), 0x5EED])
        return g

    def deactivate(self, env_ids: Sequence[int] | np.ndarray) -> None:
        """Stop stepping these envs (until their next reset)."""
        self.active[np.asarray(env_ids, dtype=np.int64)] = False

    # ------------------------------------------------------------------ ORCA bookkeeping
    def _build_pending(self) -> None:
        """Give humans whose (CrowdNav++) ORCA simulator is not built yet their neighbour range
        and their view of the others' radii, as CrowdNav++ does on a human's first ``predict``."""
        if not self._any_pending:
            return
        cfg = self.config
        mode = cfg.orca_neighbor_dist_mode
        for b, i in zip(*np.nonzero(self._pending)):
            if not cfg.randomize_attributes or mode == "fixed":
                nd = cfg.orca_neighbor_dist
            elif mode == "crowdnav":
                nd = self._nd_shared[b]
            else:
                nd = self._nd_own[b, i]
            self.human_neighbor_dist[b, i] = nd
            self._seen_radius[b, i, :] = self._orca_radius[b]
        self._pending[:] = False
        self._any_pending = False

    def _orca_args(self) -> tuple:
        cfg = self.config
        return (self._orca_radius, self._seen_radius, self.human_v_pref, self.human_goal,
                self.human_neighbor_dist, cfg.max_neighbors, float(cfg.orca_time_horizon),
                float(cfg.dt))

    # ------------------------------------------------------------------ step
    def step(self, actions: np.ndarray) -> None:
        """Advance every active env by one step with robot ``actions`` (B, 2) (vx, vy in m/s;
        clipped by norm to v_pref). Rows of inactive envs are ignored."""
        actions = np.asarray(actions, dtype=np.float64)
        if actions.shape != (self.num_envs, 2):
            raise ValueError(f"actions must have shape ({self.num_envs}, 2), got {actions.shape}")
        act = self.active
        if np.any(self.outcome[act] != RUNNING):
            bad = np.nonzero(act & (self.outcome != RUNNING))[0].tolist()
            raise RuntimeError(f"envs {bad} are done; reset them before stepping")
        if not np.all(np.isfinite(actions[act])):
            bad = np.nonzero(act & ~np.all(np.isfinite(actions), axis=1))[0].tolist()
            raise ValueError(f"non-finite actions for envs {bad}")
        cfg = self.config
        self._build_pending()
        need = act & ~self._next_valid
        if need.all():
            orca_step_batch(self.human_pos, self.human_vel, *self._orca_args(), act, self._new_vel)
        else:
            if need.any():
                orca_step_batch(self.human_pos, self.human_vel, *self._orca_args(), need,
                                self._new_vel)
            reuse = act & self._next_valid
            self._new_vel[reuse] = self._next_vel[reuse]
        _move(self.robot_pos, self.robot_vel, actions, float(cfg.robot_v_pref), self.human_pos,
              self.human_vel, self._new_vel, float(cfg.dt), act, self.t)
        self._events(act)
        # termination: timeout, collision, success (CrowdNav++ order)
        self._post(act)
        self._terminate(act)

    def _events(self, act: np.ndarray) -> None:
        cfg = self.config
        every = cfg.goal_change_every
        if cfg.random_goal_changing:
            for b in np.nonzero(act & (self.t % every == 0))[0].tolist():
                self._truth_ok[b] = False
                changed = goal_changes(self._rngs[b], cfg, self.robot_pos[b], self.robot_goal[b],
                                       self.human_pos[b], self.human_goal[b], self.human_radius[b],
                                       self.human_v_pref[b])
                self.num_goal_changes[b] += len(changed)
        if cfg.end_goal_changing and _goal_reached(self.human_pos, self.human_goal,
                                                   self.human_radius, act, self._reached):
            for b in np.nonzero(self._reached.any(axis=1))[0].tolist():
                for i in range(self.num_humans):
                    if self._reached[b, i]:
                        self._respawn(b, i)   # index order, as CrowdNav++'s loop

    def _respawn(self, b: int, i: int) -> None:
        cfg = self.config
        nh = sample_human(self._rngs[b], cfg, self.robot_pos[b], self.robot_goal[b],
                          self.human_pos[b], self.human_goal[b], self.human_radius[b])
        self.human_pos[b, i] = nh.pos
        self.human_goal[b, i] = nh.goal
        self.human_vel[b, i] = 0.0
        self.human_radius[b, i] = nh.radius
        self.human_v_pref[b, i] = nh.v_pref
        self._orca_radius[b, i] = nh.radius + cfg.orca_pad
        if nh.neighbor_dist_draw is not None:
            self._nd_own[b, i] = nh.neighbor_dist_draw
            self._nd_shared[b] = nh.neighbor_dist_draw
        if not cfg.orca_stale_radii:
            self._seen_radius[b, :, i] = self._orca_radius[b, i]
        self._pending[b, i] = True
        self._any_pending = True
        self._truth_ok[b] = False
        self.num_respawns[b] += 1

    def _post(self, mask: np.ndarray) -> None:
        """Observation-side state of the envs in ``mask`` (visibility, dmin, predictions, truth)
        and their history rows."""
        cfg = self.config
        _observe_state(self.robot_pos, float(cfg.robot_radius), self.human_pos, self.human_vel,
                       self.human_radius, self._belief_vel, float(cfg.sensing_range),
                       float(cfg.dt), bool(cfg.const_vel_lag), mask, self.visible, self.dmin,
                       self.pred, self.num_visible)
        if self.need_truth:
            self._build_pending()
            self._truth_rollout(mask)
            self._next_valid[mask] = True
            if cfg.predictor == "truth":
                self.pred[mask] = self.truth[mask]
        ids = np.nonzero(mask)[0]
        tt = self.t[ids]
        self.hist_robot_pos[ids, tt] = self.robot_pos[ids]
        self.hist_human_pos[ids, tt] = self.human_pos[ids]
        self.hist_human_radius[ids, tt] = self.human_radius[ids]
        if self.record:
            self.hist_robot_vel[ids, tt] = self.robot_vel[ids]
            self.hist_human_vel[ids, tt] = self.human_vel[ids]
            self.hist_human_goal[ids, tt] = self.human_goal[ids]
            self.hist_visible[ids, tt] = self.visible[ids]
            self.hist_pred[ids, tt] = self.pred[ids]
            if self.hist_truth is not None:
                self.hist_truth[ids, tt] = self.truth[ids]

    def _truth_rollout(self, mask: np.ndarray) -> None:
        """The humans' true future (``truth``, K steps) and first-step velocities (``_next_vel``)
        of the envs in ``mask``, from their current state.

        An env whose crowd has moved exactly along its previous rollout's first step since that
        rollout (the world's step reuses those velocities) and had no reset, respawn or goal
        change in between gets the previous rollout advanced by one step
        (:func:`evonav.sim.orca.orca_rollout_advance`: one ORCA step instead of K, the same
        numbers); the others are rolled out from scratch. ``World.advance_truth = False``
        recomputes every rollout from scratch (the reference)."""
        adv = mask & self._truth_ok & self._next_valid
        if not self.advance_truth or self.k < 2:
            adv[:] = False
        full = mask & ~adv
        args = self._orca_args()
        if adv.any():
            orca_rollout_advance(*args, adv, self.truth, self._truth_vel, self._next_vel)
        if full.any():
            orca_rollout_batch(self.human_pos, self.human_vel, *args, full, self.k, self.truth,
                               self._next_vel, self._truth_vel)
        self._truth_ok[mask] = True

    def _terminate(self, act: np.ndarray) -> None:
        cfg = self.config
        d = self.robot_pos - self.robot_goal
        reached = np.hypot(d[:, 0], d[:, 1]) < cfg.goal_threshold
        out = np.where(reached, SUCCESS, RUNNING)
        out = np.where(self.dmin < 0.0, COLLISION, out)
        out = np.where(self.t >= self.max_steps, TIMEOUT, out)
        self.outcome[act] = out[act]
