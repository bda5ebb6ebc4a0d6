"""Training crowds of several sizes: mixed densities in one vectorised env, and a curriculum
over crowd size (issue 25).

A :class:`CrowdSchedule` is a list of phases; phase ``i`` starts at ``start`` env-steps (all envs
together) and splits the ``num_envs`` training envs over crowd sizes by ``mix``
(``{human_num: share}``). One phase with one size is plain training at that size; one phase with
several sizes is a mixed-density env; several phases are a curriculum (e.g. 5 -> 10 -> 20).

:class:`MixedCrowdVecEnv` is the VecEnv: one batched :class:`~evonav.sim.env.CrowdNavVecEnv` per
crowd size (a :class:`~evonav.sim.world.World`'s arrays are sized by its crowd), concatenated in
a fixed order (sizes ascending), all padded to the same ``max_human_num`` so the observation space
is the plain env's. Each group draws its training scenarios from its own seed stream, derived from
(training seed, phase, group), inside the training block of the seed manifest.

:func:`curriculum_callback` switches phases at update boundaries: when the env-steps taken reach a
phase's ``start``, the env is rebuilt with the new split and reset (the episodes in flight are
dropped, as a restart at the new density would). The phase is a function of the model's
``num_timesteps`` only, so a training resumed from a checkpoint (``learn(...,
reset_num_timesteps=False)``) continues in the phase it had reached.

Spec forms (params.yaml ``crowd:``, CLI ``--crowd``)::

    [{"from": 0, "humans": {5: 1}}, {"from": 1000000, "humans": {10: 1}}, {"from": 2000000, "humans": {20: 1}}]
    "0:5;1000000:10;2000000:20"          # the same curriculum
    "0:5=0.25,10=0.25,20=0.5"            # one phase, mixed densities (shares of num_envs)
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from evonav.rl.crowd_schedule import (CrowdPhase, CrowdSchedule, crowd_spec, group_seed,
                                      parse_schedule)
from evonav.sim.env import BatchedVecEnv


class MixedCrowdVecEnv(BatchedVecEnv):
    """``num_envs`` training envs split over crowd sizes (one batched env per size).

    Args:
        sim_cfg: the simulator's ``SimConfig``; each group gets it with its ``human_num``
            (``max_human_num`` is raised to the schedule's largest crowd if needed).
        num_envs: total envs.
        reward: the env's ``reward=`` (a builtin name or a callable; each group wraps its own).
        seed: training seed (SB3's ``seed()`` replaces it, as for the plain env).
        schedule: the :class:`CrowdSchedule`; the env starts in ``phase``.

    Env ``i``'s crowd size is :attr:`human_nums` ``[i]``; groups are contiguous, sizes ascending.
    The groups are built at the first :meth:`reset` after a phase or seed change (SB3 seeds the
    env right after constructing it, so building in ``__init__`` would build them twice).
    """

    def __init__(self, sim_cfg: Any, num_envs: int, reward: Any, seed: int,
                 schedule: CrowdSchedule, phase: int = 0) -> None:
        from evonav.sim.env import action_space, observation_space

        hmax = max(int(sim_cfg.max_human_num), schedule.max_human_num)
        self.sim_cfg = sim_cfg.replace(max_human_num=hmax)
        self.schedule = schedule
        self.reward = reward
        self.base_seed = int(seed)
        self.groups: list[Any] = []
        self.phase = -1
        self.render_mode = None
        super().__init__(int(num_envs), observation_space(self.sim_cfg),
                         action_space(self.sim_cfg))
        self.set_phase(phase)

    def set_phase(self, phase: int) -> None:
        """Switch to ``phase``: its groups are built at the next :meth:`reset` (call it before
        stepping again)."""
        self.close()
        self.groups = []
        self._counts = self.schedule.phases[phase].counts(self.num_envs)
        self.human_nums = np.concatenate([np.full(n, h) for h, n in self._counts])
        self._bounds = np.cumsum([0] + [n for _, n in self._counts])
        self.phase = int(phase)

    def _build(self) -> None:
        from evonav.sim.env import CrowdNavVecEnv

        self.groups = [CrowdNavVecEnv(n, self.sim_cfg.replace(human_num=h), reward=self.reward,
                                      seed=group_seed(self.base_seed, self.phase, gi))
                       for gi, (h, n) in enumerate(self._counts)]

    def _cat(self, parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}

    def reset(self) -> dict[str, np.ndarray]:
        if not self.groups:
            self._build()
        return self._cat([g.reset() for g in self.groups])

    def step_async(self, actions: np.ndarray) -> None:
        a = np.asarray(actions).reshape(self.num_envs, -1)
        for g, lo, hi in zip(self.groups, self._bounds[:-1], self._bounds[1:]):
            g.step_async(a[lo:hi])

    def step_wait(self):  # type: ignore[override]
        outs = [g.step_wait() for g in self.groups]
        infos = [i for o in outs for i in o[3]]
        return (self._cat([o[0] for o in outs]), np.concatenate([o[1] for o in outs]),
                np.concatenate([o[2] for o in outs]), infos)

    def seed(self, seed: int | None = None) -> Sequence[int | None]:  # type: ignore[override]
        """Restart every group's stream from ``seed`` (rebuilds the current phase)."""
        if seed is not None:
            self.base_seed = int(seed)
            self.set_phase(self.phase)  # rebuilt from the new seed at the next reset
        return [seed] * self.num_envs

    def close(self) -> None:
        for g in self.groups:
            g.close()


def find_mixed(venv: Any) -> MixedCrowdVecEnv | None:
    """The :class:`MixedCrowdVecEnv` under a chain of VecEnv wrappers, or None."""
    while venv is not None:
        if isinstance(venv, MixedCrowdVecEnv):
            return venv
        venv = getattr(venv, "venv", None)
    return None


def curriculum_callback(schedule: CrowdSchedule) -> Any:
    """SB3 callback that puts the env in the phase of the model's ``num_timesteps`` at the start
    of training and at every update boundary (see the module docstring). ``switches`` lists
    ``(env_steps, phase)`` of every switch made."""
    from stable_baselines3.common.callbacks import BaseCallback

    class CrowdCurriculumCallback(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.schedule = schedule  # the (absolute) schedule it switches by
            self.switches: list[tuple[int, int]] = []

        def _sync(self) -> None:
            env = find_mixed(self.model.get_env())
            if env is None:
                raise RuntimeError("crowd curriculum: the training env is not a MixedCrowdVecEnv")
            want = schedule.phase_at(int(self.model.num_timesteps))
            if want == env.phase:
                return
            env.set_phase(want)
            self.model._last_obs = self.model.get_env().reset()
            self.model._last_episode_starts = np.ones(env.num_envs, bool)
            self.switches.append((int(self.model.num_timesteps), want))

        def _on_training_start(self) -> None:
            self._sync()

        def _on_rollout_start(self) -> None:
            self._sync()

        def _on_step(self) -> bool:
            return True

    return CrowdCurriculumCallback()


def crowd_setup(crowd: Any, factory: Any, custom_factory: bool,
                total_steps: int) -> tuple[Any, Any, Any]:
    """``(env_factory, callback or None, spec or None)`` for :func:`~evonav.rl.train.
    train_candidate`'s ``crowd`` argument (a relative schedule is resolved for a training of
    ``total_steps`` env-steps; the spec returned is the schedule as given, the callback's
    ``schedule`` the resolved one); no schedule leaves the factory as it is."""
    given = parse_schedule(crowd)
    if given is None:
        return factory, None, None
    sched = given.resolve(int(total_steps))
    if custom_factory:
        raise ValueError("crowd schedules build their own env: pass crowd or env_factory, not both")

    def mixed_factory(sim_cfg: Any, num_envs: int, reward: Any, seed: int) -> MixedCrowdVecEnv:
        return MixedCrowdVecEnv(sim_cfg, num_envs, reward, seed, sched)

    return mixed_factory, curriculum_callback(sched), given.to_spec()


__all__ = ["crowd_spec", "crowd_setup", "CrowdPhase", "CrowdSchedule", "parse_schedule", "group_seed", "MixedCrowdVecEnv",
           "find_mixed", "curriculum_callback"]
