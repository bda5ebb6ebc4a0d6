"""Train a policy on the batched simulator with a reward: a built-in one (CrowdNav++'s) or an
LLM candidate run through the reward sandbox.

``train_candidate`` runs in the calling process (use :mod:`evonav.rl.workers` for a separate,
limited worker process). A candidate that fails during training (any ``CandidateError`` raised by
the reward hook) ends the run with ``TrainResult.failure`` set; nothing is raised, the run folder
still holds ``train_result.json`` and the curve so far.

Run folder layout (``outdir``)::

    model.zip            the trained SB3 model (absent on failure)
    train_result.json    :class:`TrainResult` as JSON
    curve.csv            the learning curve (one row per logging point)
    sb3/                 SB3 logger output (csv: progress.csv, tensorboard: events.*)

This module holds the training loop; its parts live by job in :mod:`.reward_spec` (which reward),
:mod:`.algo` (hyper-parameters and presets), :mod:`.envs` (sim config, env factory, wrappers),
:mod:`.model` (SB3 model construction and loading, device), :mod:`.curve` (episode outcomes and
the learning curve), :mod:`.result` (:class:`TrainResult`) and :mod:`.confinement` (the worker's
confinement). Every name is re-exported here, so ``from evonav.rl.train import ...`` keeps working.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

from evonav.rl.algo import ALGO_PRESETS, AlgoConfig, get_algo_config
from evonav.rl.confinement import TRAIN_BASE_MB, TRAIN_FSIZE_MB, confine_training
from evonav.rl.curve import (CURVE_COLUMNS, curve_callback, episode_outcome, outcome_rates,
                             write_curve_csv)
from evonav.rl.envs import (ACTION_BOUND, EnvFactory, default_env_factory, finite_action_space,
                            resolve_sim_config, training_env_seed, training_sim_config,
                            wrap_learner_env)
from evonav.rl.flatobs import layout_name, wrap_flat
from evonav.rl.model import build_model, load_model, resolve_device
from evonav.rl.precision import precision_of, set_bf16
from evonav.rl.policies import PolicyConfig, get_policy_config, wrap_env_for_policy
from evonav.rl.result import TrainResult, set_failure
from evonav.rl.reward_spec import (RewardSpec, as_reward_spec, build_reward,
                                   candidate_error_types, limits_obj)

# the names these had when they lived here (tests, docs and the workers import some of them)
_confine = confine_training
_outcome = episode_outcome
_curve_callback = curve_callback
_set_failure = set_failure
_limits_obj = limits_obj


def train_candidate(
    reward_spec: RewardSpec | str | Mapping[str, Any],
    algo: str | AlgoConfig | Mapping[str, Any],
    policy_cfg: str | PolicyConfig | Mapping[str, Any],
    sim_cfg: Any,
    steps: int,
    seed: int,
    outdir: str | os.PathLike,
    *,
    torch_threads: int | None = 1,
    log_formats: Sequence[str] = ("csv",),
    device: str = "cpu",
    env_factory: EnvFactory | None = None,
    save_model: bool = True,
    curve_rows: int = 100,
    process_limits: Any = None,
    callbacks: Sequence[Any] = (),
    flat_obs: bool = False,
    bf16: bool = False,
    crowd: Any = None,
) -> TrainResult:
    """Train a fresh policy for ``steps`` env-steps with the reward ``reward_spec``.

    :param reward_spec: builtin reward or candidate (see :class:`RewardSpec`, :func:`as_reward_spec`).
    :param algo: :class:`AlgoConfig` or a preset name from :data:`ALGO_PRESETS`.
    :param policy_cfg: :class:`PolicyConfig` or a preset name from ``POLICY_PRESETS``.
    :param sim_cfg: the simulator's ``SimConfig`` (or a dict of its fields, or None for defaults).
    :param steps: total env-steps (all envs together); SB3 rounds up to whole rollouts.
    :param seed: training seed (torch, numpy, SB3, and the training scenarios).
    :param outdir: run folder (created).
    :param torch_threads: ``torch.set_num_threads`` (None = leave as is).
    :param log_formats: SB3 logger formats into ``outdir/sb3`` ("csv", "tensorboard", "log",
        "json"); empty = no SB3 files.
    :param device: "cpu", "cuda" or "auto".
    :param env_factory: builds the VecEnv (tests pass a fake); default :func:`default_env_factory`.
    :param save_model: write ``outdir/model.zip``.
    :param curve_rows: about how many rows the learning curve gets.
    :param process_limits: reward-sandbox limits (``SandboxLimits`` or dict) to confine *this
        process* with :func:`~evonav.rl.confinement.confine_training` before the reward is
        built (the candidate's module body runs confined). Irreversible: only pass it in a
        dedicated worker process (:mod:`evonav.rl.workers` confines itself instead).
    :param callbacks: extra SB3 callbacks (e.g. :func:`evonav.rl.monitor.make_eval_callback`).
    :param flat_obs: train on flat float32 observations (:mod:`evonav.rl.flatobs`): a speed
        option, the same network and parameters; recorded as ``extra["obs_layout"]``
        ("dict" | "flat") and, when flat, in the saved model's extractor kwargs.
    :param bf16: run the attention extractor under bf16 autocast in the rollout and the update
        (:mod:`evonav.rl.precision`; changes the numbers, so it is part of run keys). Recorded
        as ``extra["precision"]`` ("fp32" | "bf16-autocast"); the saved model is float32. For a
        policy without the attention extractor (DS-RNN) the training stays float32 and
        ``extra["bf16_skipped"]`` says why.
    :param crowd: crowd sizes during training (:mod:`evonav.rl.crowd`: a
        :class:`~evonav.rl.crowd.CrowdSchedule` or its spec): mixed densities and / or a
        curriculum; None = every env at ``sim_cfg.human_num`` (the plain env, as before).
        Recorded as ``extra["crowd"]`` and the phase switches as ``extra["crowd_switches"]``.
    :return: :class:`TrainResult`; a failing candidate gives ``ok=False`` and its ``failure``.
    :raises ValueError: on bad configuration (before any training starts).
    """
    import torch
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import VecMonitor

    spec = as_reward_spec(reward_spec)
    acfg = get_algo_config(algo)
    pcfg = get_policy_config(policy_cfg)
    if acfg.algo != pcfg.algo:
        raise ValueError(f"algo {acfg.algo!r} does not match policy {pcfg.name!r} ({pcfg.algo!r})")
    if not isinstance(bf16, bool):
        raise ValueError(f"bf16 must be true or false, got {bf16!r}")
    steps = int(steps)
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    bad_fmt = set(log_formats) - {"csv", "tensorboard", "log", "json", "stdout"}
    if bad_fmt:
        raise ValueError(f"unknown SB3 log formats {sorted(bad_fmt)}")
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    device = resolve_device(device)
    if torch_threads is not None:
        torch.set_num_threads(int(torch_threads))
    set_random_seed(int(seed))
    sim = resolve_sim_config(sim_cfg) if env_factory is None else sim_cfg
    factory = env_factory or default_env_factory
    from evonav.rl.crowd import crowd_setup

    factory, crowd_cb, crowd_spec = crowd_setup(crowd, factory, env_factory is not None, steps)
    callbacks = [*callbacks, *([crowd_cb] if crowd_cb is not None else [])]

    result = TrainResult(ok=True, reward=spec.name, reward_kind=spec.kind, algo=acfg.algo,
                         policy=pcfg.name, seed=int(seed), device=device, outdir=str(outdir),
                         extra={"algo_config": acfg.to_dict(), "policy_config": pcfg.to_dict(),
                                "steps_requested": steps})
    if crowd_spec is not None:
        result.extra["crowd"] = crowd_spec
    cand_errors = candidate_error_types()
    t0, c0 = time.perf_counter(), time.process_time()
    model = None
    ccb = None
    cb = curve_callback(curve_rows, steps)
    env = None
    reward: Any = None
    if process_limits is not None:  # before the candidate's module body runs
        result.extra["process_limits"] = confine_training(process_limits, outdir=outdir,
                                                           device=device)
    try:
        try:
            reward = build_reward(spec)
            env = factory(training_sim_config(sim, acfg), acfg.num_envs, reward,
                          training_env_seed(int(seed)))
        except cand_errors as e:  # e.g. the candidate does not load / compile
            set_failure(result, e, 0)
        else:
            env, layout = wrap_flat(wrap_env_for_policy(VecMonitor(finite_action_space(env)),
                                                        pcfg), bool(flat_obs))
            result.extra["obs_layout"] = layout_name(layout)
            env = wrap_learner_env(env, acfg)
            model = build_model(acfg, pcfg, env, seed=int(seed), device=device, obs_layout=layout)
            if bf16 and not set_bf16(model.policy, True):
                result.extra["bf16_skipped"] = f"policy {pcfg.name!r} has no attention extractor"
            result.extra["precision"] = precision_of(model.policy)
            model.set_logger(configure(str(outdir / "sb3"), list(log_formats)))
            from evonav.rl.components import component_callback

            ccb = component_callback(reward, steps)  # None unless the reward logs components
            try:
                model.learn(total_timesteps=steps,
                            callback=[cb, *callbacks] + ([ccb] if ccb else []),
                            progress_bar=False)
            except cand_errors as e:
                set_failure(result, e, int(model.num_timesteps))
            result.env_steps = int(model.num_timesteps)
    finally:
        result.wall_s = round(time.perf_counter() - t0, 3)
        result.cpu_s = round(time.process_time() - c0, 3)
        result.gpu_s = result.wall_s if str(result.device).startswith("cuda") else 0.0
        for obj in (env, reward):
            close = getattr(obj, "close", None)
            if callable(close):
                try:
                    close()
                except Exception:  # pragma: no cover - closing must not hide the real outcome
                    pass
    if model is not None:
        last = cb.rows[-1]["env_steps"] if cb.rows else -float("inf")
        if not cb.rows or (cb._eps and cb.num_timesteps - last >= cb.interval / 2):
            cb.flush()  # a final row only when it covers at least half an interval
        result.curve = cb.rows
        if crowd_cb is not None:
            result.extra["crowd_switches"] = [list(x) for x in crowd_cb.switches]
            if crowd_cb.schedule.to_spec() != crowd_spec:  # a relative schedule, as run
                result.extra["crowd_resolved"] = crowd_cb.schedule.to_spec()
        if ccb is not None:
            from evonav.rl.components import finish

            result.extra["components"] = finish(ccb, outdir)
        if result.ok and save_model:
            path = outdir / "model.zip"
            model.save(str(path))
            result.model_path = str(path)
        if model.logger is not None:
            model.logger.close()
    write_curve_csv(outdir / "curve.csv", result.curve)
    from evonav.runrecord import write_json

    write_json(outdir / "train_result.json", result.to_dict())
    return result


__all__ = [
    "RewardSpec", "as_reward_spec", "build_reward", "candidate_error_types", "AlgoConfig",
    "ALGO_PRESETS", "get_algo_config", "build_model", "load_model", "TrainResult",
    "CURVE_COLUMNS", "train_candidate", "default_env_factory", "resolve_sim_config",
    "training_env_seed", "resolve_device", "write_curve_csv",
]
