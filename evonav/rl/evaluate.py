"""Evaluate trained SB3 policies with the simulator's evaluation runner and metrics.

A trained model is wrapped as a batched robot policy (:class:`SB3RobotPolicy`, the
``evonav.sim.policies.RobotPolicy`` protocol) and run through
:func:`evonav.sim.evaluate.evaluate_episodes`: deterministic actions (the Gaussian's mean), the
fixed scenario seeds in order, CrowdNav++'s test phase (ground-truth futures for ITR/SD), the
metrics of :mod:`evonav.sim.metrics` (SR CR TR NT PL ITR SD). Recurrent state and the
robot-state history are reset at the start of every episode, per env slot.

Other human counts: ``human_nums=(5, 10, 15, 20)`` evaluates the same seeds with
``SimConfig.human_num = H`` (``max_human_num`` stays the training value, so the observation shape
the policy saw in training is kept).

Precision: the policy always runs in float32 here, also a model trained with ``bf16`` autocast
(saved in float32) and a model still training in bf16 (the in-training evaluation curve):
:func:`evonav.rl.precision.full_precision` around every forward.

Speed (``benchmarks/eval_speed.py``; the results are bit-identical to SB3's ``predict`` on
every slot, ``tests/test_rl_evaluate_fast.py``): the evaluation runs with one torch thread
(``torch_threads``; a second thread on a loaded 2-core machine made it 15-40x slower), a
feed-forward policy's mean action is a direct no-grad forward on the active env slots only
(:meth:`SB3RobotPolicy.mean_action`), and all episodes of one H run in one batch
(``eval.batch_size``, default 128), every H of ``human_nums`` in lock step (one forward per
step for all of them; :func:`evonav.sim.evaluate.evaluate_episode_groups`).
"""

from __future__ import annotations

import contextlib
import math
import os
from typing import Any, Callable, Iterator, Mapping, Sequence

import numpy as np
import pandas as pd

from evonav.rl.defaults import EVAL_BATCH_SIZE
from evonav.rl.policies import HISTORY_KEY, ROBOT_FEATURES, PolicyConfig, get_policy_config
from evonav.rl.precision import autocast_modules, full_precision

#: Default env slots stepped together by :func:`evaluate_model` (params ``eval.batch_size``),
#: kept in :mod:`evonav.rl.defaults` for the modules that must not import torch.
DEFAULT_BATCH_SIZE = EVAL_BATCH_SIZE


@contextlib.contextmanager
def torch_threads_set(n: int | None) -> Iterator[None]:
    """Run the block with ``torch.set_num_threads(n)`` and restore the previous count after
    (None: leave the thread count alone)."""
    if n is None:
        yield
        return
    import torch

    if int(n) < 1:
        raise ValueError(f"torch_threads must be >= 1 or None, got {n}")
    before = torch.get_num_threads()
    torch.set_num_threads(int(n))
    try:
        yield
    finally:
        torch.set_num_threads(before)


class SB3RobotPolicy:
    """A trained SB3 / sb3-contrib model as a batched robot policy for the simulator.

    :param model: PPO / A2C / RecurrentPPO model.
    :param policy_cfg: the policy config it was trained with (decides history / recurrence).
    :param deterministic: use the distribution's mode (True for evaluation).
    :param name: policy label written into the records.
    :param direct: with a deterministic feed-forward policy (recurrence "none" / "framestack",
        diagonal Gaussian, no squashing), compute the mean action with a direct no-grad forward of
        the policy (:meth:`mean_action`) on the *active* env slots only, instead of SB3's
        ``predict`` on every slot. Same operations on the same rows, so the same actions (see
        :meth:`mean_action`); recurrent policies always use ``predict``. False: always
        ``predict`` on every slot (the reference path).

    ``reset(world, env_ids)`` marks those slots as starting a new episode; ``act(world)`` returns
    ``(B, 2)`` actions (m/s) for all slots (inactive slots get 0; the world ignores them).
    """

    #: Rows of a direct forward are padded to at least this many: torch's CPU GEMM (MKL) gives a
    #: row slightly different results when the batch has fewer than 16 rows (gemv for 1 row,
    #: another kernel below 16 for the 2-wide action head), never above; padding keeps every
    #: row's action independent of how many other slots are still running.
    MIN_ROWS = 16

    def __init__(self, model: Any, policy_cfg: PolicyConfig | str | Mapping[str, Any], *,
                 deterministic: bool = True, name: str = "", direct: bool = True) -> None:
        self.model = model
        self.cfg = get_policy_config(policy_cfg)
        self.deterministic = bool(deterministic)
        self.name = name or self.cfg.name
        self.direct = bool(direct) and self.deterministic and _has_mean_action(model, self.cfg)
        from evonav.rl.flatobs import model_layout

        #: flat-observation layout of a model trained with ``flat_obs`` (None: Dict observations)
        self.layout = model_layout(model)
        #: the policy's autocast-capable modules; every forward here runs with them in float32
        pol = getattr(model, "policy", None)
        self._amp = autocast_modules(pol) if pol is not None else []
        self._n = 0
        self._start = np.zeros(0, bool)
        self._state: Any = None
        self._hist: np.ndarray | None = None

    @property
    def acts_on_observations(self) -> bool:
        """True on the direct path: :meth:`act` reads only ``num_envs``, ``active`` and
        ``observe(ids)``, so several worlds can be batched together
        (:class:`evonav.sim.rollout.WorldGroup`, every H of an evaluation in lock step)."""
        return self.direct

    def _ensure(self, n: int) -> None:
        if n != self._n:
            self._n = n
            self._start = np.ones(n, bool)
            self._state = None
            self._hist = (np.zeros((n, self.cfg.history_len, ROBOT_FEATURES), np.float32)
                          if self.cfg.recurrence == "framestack" else None)

    def reset(self, world: Any, env_ids: np.ndarray) -> None:
        self._ensure(int(world.num_envs))
        self._start[np.asarray(env_ids, dtype=np.int64)] = True

    def observe(self, obs: Mapping[str, np.ndarray],
                rows: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Add the policy's extra inputs (robot history) to a raw observation batch.

        :param obs: observation batch of ``n`` rows.
        :param rows: the env slots of those rows (None: all slots, ``n == num_envs``); only
            their histories advance (a slot's history restarts at its episode's first frame).
        """
        out = dict(obs)
        if self._hist is not None:
            n = obs["robot_node"].shape[0]
            frame = np.concatenate([obs["temporal_edges"].reshape(n, -1),
                                    obs["robot_node"].reshape(n, -1)], axis=1)
            sel = slice(None) if rows is None else rows
            h = self._hist[sel]          # a view (all slots) or a copy (the given rows)
            h[:, :-1] = h[:, 1:].copy()
            h[:, -1] = frame
            s = np.flatnonzero(self._start[sel])
            h[s] = frame[s][:, None, :]
            self._hist[sel] = h
            out[HISTORY_KEY] = h.reshape(n, -1).copy()
        return out

    def model_input(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray] | np.ndarray:
        """An :meth:`observe`-d batch in the model's layout: the Dict itself, or ``(n, size)``
        float32 for a model trained on flat observations (:mod:`evonav.rl.flatobs`)."""
        return obs if self.layout is None else self.layout.flatten(obs)

    def mean_action(self, obs: Mapping[str, np.ndarray] | np.ndarray) -> np.ndarray:
        """Deterministic actions ``(n, 2)`` float32 of a feed-forward policy for ``n`` observation
        rows (already :meth:`observe`-d and in the model's layout, :meth:`model_input`), without
        SB3's ``predict`` wrapper.

        The operations of ``ActorCriticPolicy.predict(obs, deterministic=True)``: the same
        ``extract_features`` (``preprocess_obs`` + the actor's extractor), ``mlp_extractor
        .forward_actor``, ``action_net`` (the Gaussian's mean, which is its mode) and the clip to
        the action space; what is left out is the per-call bookkeeping (eval-mode walk over all
        modules, deep copy of the observation, distribution object). Rows are padded to
        :attr:`MIN_ROWS` (copies of the first row), see there.
        """
        import torch as th
        from stable_baselines3.common.policies import BasePolicy

        p = self.model.policy
        if p.training:
            p.set_training_mode(False)
        flat = not isinstance(obs, Mapping)
        n = obs.shape[0] if flat else obs["robot_node"].shape[0]
        pad = self.MIN_ROWS - n

        def tensor(v: Any) -> Any:
            x = th.as_tensor(np.asarray(v), device=p.device)
            return th.cat([x, x[:1].expand(pad, *x.shape[1:])], 0) if pad > 0 else x

        with th.inference_mode(), full_precision(self._amp):
            t = tensor(obs) if flat else {k: tensor(v) for k, v in obs.items()}
            feats = BasePolicy.extract_features(p, t, p.pi_features_extractor)
            mean = p.action_net(p.mlp_extractor.forward_actor(feats))
        act = mean.cpu().numpy()[:n].reshape((-1, *p.action_space.shape))
        return np.clip(act, p.action_space.low, p.action_space.high)

    def act_obs(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        """Actions ``(n, 2)`` for a raw observation batch of ``n`` envs."""
        n = obs["robot_node"].shape[0]
        self._ensure(n)
        o = self.model_input(self.observe(obs))
        if self.direct:
            act = self.mean_action(o)
        elif self.cfg.recurrence in ("gru", "srnn"):
            with full_precision(self._amp):
                act, self._state = self.model.predict(o, state=self._state,
                                                      episode_start=self._start.astype(np.float32),
                                                      deterministic=self.deterministic)
        else:
            with full_precision(self._amp):
                act, _ = self.model.predict(o, deterministic=self.deterministic)
        self._start[:] = False
        return np.asarray(act, dtype=np.float64).reshape(n, 2)

    def act(self, world: Any) -> np.ndarray:
        if not self.direct:
            return self.act_obs(world.observe())
        b = int(world.num_envs)
        self._ensure(b)
        out = np.zeros((b, 2))
        ids = np.flatnonzero(world.active)
        if ids.size:
            o = self.observe(world.observe(ids), rows=ids)
            out[ids] = self.mean_action(self.model_input(o))
            self._start[ids] = False
        return out


def _has_mean_action(model: Any, cfg: PolicyConfig) -> bool:
    """Whether :meth:`SB3RobotPolicy.mean_action` computes exactly what ``model.predict(...,
    deterministic=True)`` does: a feed-forward SB3 ``ActorCriticPolicy`` whose prediction
    methods are SB3's own, with a diagonal Gaussian, an unsquashed Box action space and a Dict
    observation or a flat one with its layout (:mod:`evonav.rl.flatobs`)."""
    if model is None or cfg.recurrence not in ("none", "framestack"):
        return False
    from gymnasium import spaces
    from stable_baselines3.common.distributions import DiagGaussianDistribution
    from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy

    p = getattr(model, "policy", None)
    if not isinstance(p, ActorCriticPolicy):
        return False
    cls = type(p)
    same = all(getattr(cls, m) is getattr(base, m) for m, base in (
        ("predict", BasePolicy), ("_predict", ActorCriticPolicy),
        ("get_distribution", ActorCriticPolicy), ("extract_features", ActorCriticPolicy),
        ("_get_action_dist_from_latent", ActorCriticPolicy)))
    return (same and type(p.action_dist) is DiagGaussianDistribution and not p.squash_output
            and isinstance(p.action_space, spaces.Box)
            and (isinstance(p.observation_space, spaces.Dict)
                 or getattr(p.features_extractor, "layout", None) is not None)
            and getattr(type(model), "predict", None) is _base_predict())


def _base_predict() -> Any:
    from stable_baselines3.common.base_class import BaseAlgorithm

    return BaseAlgorithm.predict


def load_policy(model_path: str | os.PathLike, policy_cfg: PolicyConfig | str | Mapping[str, Any],
                *, name: str = "", device: str = "cpu") -> SB3RobotPolicy:
    """Load a saved model (``model.zip`` of a training run) as an :class:`SB3RobotPolicy`."""
    from evonav.rl.train import load_model

    cfg = get_policy_config(policy_cfg)
    if not os.path.isfile(model_path):
        raise FileNotFoundError(f"no trained model at {model_path}")
    return SB3RobotPolicy(load_model(model_path, cfg, device=device), cfg, name=name)


def evaluate_model(policy: SB3RobotPolicy, seeds: Sequence[int] | Any, sim_cfg: Any = None, *,
                   human_nums: Sequence[int] | None = None, policy_name: str | None = None,
                   batch_size: int = DEFAULT_BATCH_SIZE, horizon_steps: int | None = None,
                   crowdnav_compat: bool = False, keep_records: bool = False,
                   extra_columns: Mapping[str, Any] | None = None,
                   torch_threads: int | None = 1,
                   on_record: Callable[[Any], None] | None = None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Evaluate ``policy`` on ``seeds``; return ``(episodes, summary)``.

    :param policy: the wrapped model (:class:`SB3RobotPolicy` or :func:`load_policy`).
    :param seeds: a ``SeedManifest`` or a list of distinct scenario seeds.
    :param sim_cfg: ``SimConfig`` (or dict of fields; None = defaults). Switched to the test phase
        by the runner.
    :param human_nums: evaluate once per human count H (None: the config's own).
    :param policy_name: ``policy`` column value (default the policy's name).
    :param batch_size: envs stepped together (speed and memory only, never results: each
        episode depends on its seed alone, and the direct forward of
        :class:`SB3RobotPolicy` pads its rows so that torch gives every row the same numbers
        whatever the batch; ``tests/test_rl_evaluate_fast.py``). Memory of the episode
        histories: ~0.8 MB per slot at 20 humans.
    :param horizon_steps: cut episodes at this many steps (Stage II's T_short): the episode times
        out at ``horizon_steps * dt`` (``time_limit`` is set accordingly).
    :param crowdnav_compat: CrowdNav++'s PL / NT conventions (see :mod:`evonav.sim.metrics`).
    :param keep_records: also keep the EpisodeRecords (attached as ``episodes.attrs["records"]``).
    :param extra_columns: constant columns added to every episode row (e.g. ``train_seed``).
    :param torch_threads: torch CPU threads during the evaluation (restored after; None = leave
        as is). One thread: the batches are small, and a second thread on a loaded machine
        makes every forward many times slower (measured: 5-11 ms instead of 0.3-0.6 ms per
        env-step, ``benchmarks/eval_speed.py``); the results do not change.
    :param on_record: called with every finished EpisodeRecord, each H's in manifest order
        (e.g. :mod:`evonav.rl.horizon` takes Stage II's short-horizon view from it).
    :return: per-episode table (one row per episode and H) and its summary by setting/policy/H.
    """
    from evonav.rl.train import resolve_sim_config
    from evonav.sim.evaluate import evaluate_episode_groups, evaluate_episodes
    from evonav.sim.metrics import summarize

    cfg = resolve_sim_config(sim_cfg)
    if horizon_steps is not None:
        if int(horizon_steps) < 1:
            raise ValueError(f"horizon_steps must be >= 1, got {horizon_steps}")
        cfg = cfg.replace(time_limit=int(horizon_steps) * cfg.dt + cfg.timeout_margin)
    hs = [cfg.human_num] if human_nums is None else [int(h) for h in human_nums]
    bad = [h for h in hs if not 0 < h <= cfg.max_human_num]
    if bad:
        raise ValueError(f"human counts {bad} outside 1..max_human_num={cfg.max_human_num}")
    frames, records = [], []
    name = policy_name or policy.name
    cfgs = [cfg if h == cfg.human_num else cfg.replace(human_num=h) for h in hs]
    kw = dict(policy_name=name, batch_size=batch_size, crowdnav_compat=crowdnav_compat,
              keep_records=keep_records, on_record=on_record)
    with torch_threads_set(torch_threads):
        if getattr(policy, "acts_on_observations", False) and len(cfgs) > 1:
            evs = evaluate_episode_groups(policy, seeds, cfgs, **kw)   # every H in lock step
        else:
            evs = [evaluate_episodes(policy, seeds, c, **kw) for c in cfgs]
    for ev in evs:
        frames.append(ev.episodes)
        records.extend(ev.records)
    episodes = pd.concat(frames, ignore_index=True)
    for k, v in (extra_columns or {}).items():
        episodes[k] = v
    summary = summarize(episodes, crowdnav_compat=crowdnav_compat)
    if keep_records:
        episodes.attrs["records"] = records
    return episodes, summary


def seed_mean_std(episodes: pd.DataFrame, *, seed_col: str = "train_seed",
                  by: Sequence[str] = ("setting", "policy", "H"),
                  metrics: Sequence[str] = ("SR", "CR", "TR", "NT", "PL", "ITR", "SD"),
                  crowdnav_compat: bool = False) -> pd.DataFrame:
    """Mean and std *across training seeds* of each seed's aggregate metrics.

    ``episodes`` holds the episodes of several trainings, told apart by ``seed_col``. Returns one
    row per ``by`` group with ``<M>`` (mean over seeds), ``<M>_std`` (sample std over seeds, NaN
    with one seed) and ``n_seeds``.
    """
    from evonav.sim.metrics import aggregate

    if seed_col not in episodes.columns:
        raise ValueError(f"episodes table has no {seed_col!r} column")
    rows = []
    for key, g in episodes.groupby(list(by), sort=True, dropna=False):
        key = key if isinstance(key, tuple) else (key,)
        per = [aggregate(gs, crowdnav_compat=crowdnav_compat) for _, gs in g.groupby(seed_col)]
        row: dict[str, Any] = dict(zip(by, key))
        row["n_seeds"] = len(per)
        for m in metrics:
            vals = np.array([p[m] for p in per], dtype=float)
            fin = vals[np.isfinite(vals)]
            row[m] = float(fin.mean()) if fin.size else math.nan
            row[f"{m}_std"] = float(fin.std(ddof=1)) if fin.size > 1 else math.nan
        rows.append(row)
    return pd.DataFrame(rows)


def failed_metrics(time_limit: float = 50.0) -> dict[str, float]:
    """Metric tuple of a training that failed (worst possible): no success, every episode a
    collision, NT = time limit, ITR 100 %, SD 0 m, PL NaN (no path)."""
    return {"SR": 0.0, "CR": 1.0, "TR": 0.0, "NT": float(time_limit), "PL": math.nan,
            "ITR": 100.0, "SD": 0.0, "failed": 1.0}


__all__ = ["SB3RobotPolicy", "load_policy", "evaluate_model", "seed_mean_std", "failed_metrics",
           "torch_threads_set", "DEFAULT_BATCH_SIZE"]
