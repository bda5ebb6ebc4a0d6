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
"""

from __future__ import annotations

import csv
import math
import os
import time
import traceback
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Callable, Literal, Mapping, Sequence

import numpy as np

from evonav.rl.policies import PolicyConfig, get_policy_config, policy_spec, wrap_env_for_policy

# ------------------------------------------------------------------------------------ rewards


@dataclass(frozen=True)
class RewardSpec:
    """Which reward the env uses during training.

    Attributes:
        kind: "builtin" (a reward the simulator ships, e.g. CrowdNav++'s) or "candidate" (code
            defining ``compute_reward(inst, traj)``, run through the sandbox).
        name: builtin reward name, or a label for the candidate (recorded in results).
        source: candidate source code (kind "candidate"; or give ``path``).
        path: file holding the candidate source.
        limits: sandbox limits (dict of the reward runtime's limit fields); None = its defaults.
        components: name of a function returning ``(total, {name: value})`` whose components
            are logged during training (:mod:`evonav.rl.components`); None = no logging.
    """

    kind: Literal["builtin", "candidate"] = "builtin"
    name: str = "crowdnav"
    source: str | None = None
    path: str | None = None
    limits: Mapping[str, Any] | None = None
    components: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in ("builtin", "candidate"):
            raise ValueError(f"RewardSpec.kind must be 'builtin' or 'candidate', got {self.kind!r}")
        if self.kind == "candidate" and not (self.source or self.path):
            raise ValueError("a candidate RewardSpec needs 'source' or 'path'")
        if not isinstance(self.name, str) or not self.name:
            raise ValueError("RewardSpec.name must be a non-empty string")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["limits"] = dict(self.limits) if self.limits is not None else None
        if d["components"] is None:
            d.pop("components")  # keeps older task fingerprints (checkpoints) valid
        return d

    def candidate_source(self) -> str:
        """The candidate's code (reads ``path`` if no ``source``)."""
        if self.source:
            return self.source
        if not self.path:
            raise ValueError("RewardSpec has no source or path")
        return Path(self.path).read_text()


def as_reward_spec(spec: RewardSpec | str | Mapping[str, Any]) -> RewardSpec:
    """Accept a RewardSpec, a dict of its fields, or a string: ``"builtin:<name>"`` / a builtin
    name, or ``"file:<path>"`` for a candidate file."""
    if isinstance(spec, RewardSpec):
        return spec
    if isinstance(spec, str):
        if spec.startswith("file:"):
            p = spec[5:]
            return RewardSpec(kind="candidate", name=Path(p).stem, path=p)
        name = spec[8:] if spec.startswith("builtin:") else spec
        return RewardSpec(kind="builtin", name=name)
    if isinstance(spec, Mapping):
        known = {f.name for f in fields(RewardSpec)}
        bad = set(spec) - known
        if bad:
            raise ValueError(f"unknown RewardSpec keys: {sorted(bad)}")
        return RewardSpec(**dict(spec))
    raise TypeError(f"reward spec must be RewardSpec, str or dict, got {type(spec).__name__}")


def candidate_error_types() -> tuple[type[BaseException], ...]:
    """The reward runtime's ``CandidateError`` (empty tuple if that module is not available)."""
    try:
        from evonav.rewards.errors import CandidateError
    except ImportError:  # pragma: no cover - the reward runtime is part of the package
        return ()
    return (CandidateError,)


def build_reward(spec: RewardSpec) -> Any:
    """What the env's ``reward=`` argument takes: the builtin name, or a ``GuardedReward``."""
    if spec.kind == "builtin":
        return spec.name
    from evonav.rewards.loader import load_candidate
    from evonav.rewards.sandbox import GuardedReward

    if spec.components:
        from evonav.rl.components import ComponentReward

        lim = None if spec.limits is None else _limits_obj(spec.limits)
        return ComponentReward(spec.candidate_source(), spec.components, lim)
    cand = load_candidate(spec.candidate_source())
    if spec.limits is None:
        return GuardedReward(cand)
    return GuardedReward(cand, _limits_obj(spec.limits))


def _limits_obj(limits: Mapping[str, Any] | Any) -> Any:
    """Turn a dict into the sandbox's limits object (passes objects through)."""
    if not isinstance(limits, Mapping):
        return limits
    from evonav.rewards import sandbox

    cls = getattr(sandbox, "SandboxLimits", None) or getattr(sandbox, "Limits", None)
    return cls(**dict(limits)) if cls is not None else dict(limits)


# --------------------------------------------------------------------------------- algorithms


@dataclass(frozen=True)
class AlgoConfig:
    """RL algorithm hyper-parameters (SB3 names). ``batch_size = num_envs * n_steps / n_minibatches``.

    Attributes:
        algo: "ppo" or "a2c" (PPO with a "gru" policy runs sb3-contrib RecurrentPPO).
        num_envs: parallel envs of the batched simulator (CrowdNav++: 16 processes).
        n_steps: rollout length per env per update (CrowdNav++: 30).
        n_epochs, n_minibatches: PPO epochs and minibatches per update (CrowdNav++: 5, 2).
        learning_rate: Adam (PPO; eps 1e-5, SB3's default) or RMSprop (A2C) step size.
        gamma, gae_lambda: discount and GAE lambda.
        clip_range: PPO ratio clip; clip_range_vf: value clip (None = off).
        ent_coef, vf_coef, max_grad_norm: loss weights and gradient clipping.
        normalize_advantage: per-minibatch advantage normalisation.
        normalize_reward: scale training rewards by a running std of the discounted return
            (SB3 ``VecNormalize(norm_obs=False, norm_reward=True)``; CrowdNav++: off). Only the
            learner sees scaled rewards; the logged episode returns and the saved policy are
            unchanged (no statistics are needed to run it).
        bootstrap_timeouts: report a timeout to the learner as a truncation, so its value is
            bootstrapped (CrowdNav++: off, a timeout is terminal with reward 0).
        target_kl: stop a PPO update's epochs early when the approximate KL exceeds 1.5x this
            (None = never; SB3's meaning).
    """

    algo: Literal["ppo", "a2c"] = "ppo"
    num_envs: int = 16
    n_steps: int = 30
    n_epochs: int = 5
    n_minibatches: int = 2
    learning_rate: float = 4e-5
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    clip_range_vf: float | None = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    normalize_advantage: bool = True
    normalize_reward: bool = False
    bootstrap_timeouts: bool = False
    target_kl: float | None = None

    def __post_init__(self) -> None:
        if self.algo not in ("ppo", "a2c"):
            raise ValueError(f"AlgoConfig.algo must be 'ppo' or 'a2c', got {self.algo!r}")
        for n in ("num_envs", "n_steps", "n_epochs", "n_minibatches"):
            if int(getattr(self, n)) < 1:
                raise ValueError(f"AlgoConfig.{n} must be >= 1")
        if (self.algo == "ppo" and (self.num_envs * self.n_steps) % self.n_minibatches):
            raise ValueError("num_envs * n_steps must be divisible by n_minibatches")
        if not (self.learning_rate > 0 and math.isfinite(self.learning_rate)):
            raise ValueError("learning_rate must be a positive finite number")

    @property
    def rollout_steps(self) -> int:
        """Env steps per update (num_envs * n_steps)."""
        return self.num_envs * self.n_steps

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


#: Named hyper-parameter sets. "ppo_paper" = CrowdNav++ arguments.py; "ppo_laptop" = the laptop
#: recipe (issue 11 sweep, docs/fidelity.md "Training recipe and speed"): lr 3e-4, 16 envs x 64
#: steps, 4 epochs of batch 256, rewards scaled by the running return std, timeouts bootstrapped;
#: "ppo_laptop_v0" = the laptop recipe before issue 11 (no reward scaling, timeouts terminal);
#: "a2c_proxy" = SB3's A2C defaults (RMSprop lr 7e-4, n_steps 5) on 8 envs.
ALGO_PRESETS: dict[str, AlgoConfig] = {
    "ppo_paper": AlgoConfig(),
    "ppo_laptop": AlgoConfig(num_envs=16, n_steps=64, n_epochs=4, n_minibatches=4,
                             learning_rate=3e-4, clip_range_vf=None, normalize_reward=True,
                             bootstrap_timeouts=True),
    "ppo_laptop_v0": AlgoConfig(num_envs=16, n_steps=64, n_epochs=4, n_minibatches=4,
                                learning_rate=3e-4, clip_range_vf=None),
    "a2c_proxy": AlgoConfig(algo="a2c", num_envs=8, n_steps=5, n_epochs=1, n_minibatches=1,
                            learning_rate=7e-4, gae_lambda=1.0, clip_range_vf=None),
}


def get_algo_config(cfg: str | AlgoConfig | Mapping[str, Any]) -> AlgoConfig:
    """Resolve a preset name, a dict of fields (optionally with ``preset`` as the base) or a config."""
    if isinstance(cfg, AlgoConfig):
        return cfg
    if isinstance(cfg, str):
        if cfg not in ALGO_PRESETS:
            raise ValueError(f"unknown algo preset {cfg!r}; choose from {sorted(ALGO_PRESETS)}")
        return ALGO_PRESETS[cfg]
    if isinstance(cfg, Mapping):
        d = dict(cfg)
        base = get_algo_config(d.pop("preset")) if "preset" in d else AlgoConfig()
        known = {f.name for f in fields(AlgoConfig)}
        bad = set(d) - known
        if bad:
            raise ValueError(f"unknown AlgoConfig keys: {sorted(bad)}")
        return replace(base, **d)
    raise TypeError(f"algo config must be a preset name, dict or AlgoConfig, got {type(cfg)}")


def build_model(algo: AlgoConfig, policy: PolicyConfig, env: Any, *, seed: int,
                device: str = "cpu") -> Any:
    """Construct the SB3 / sb3-contrib model for ``env`` (already wrapped for the policy, see
    ``wrap_env_for_policy``). An unbounded action space is given finite bounds
    (:func:`finite_action_space`)."""
    if algo.algo != policy.algo:
        raise ValueError(f"algo config is {algo.algo!r} but policy {policy.name!r} is for "
                         f"{policy.algo!r}")
    env = finite_action_space(env)
    pol, kw = policy_spec(policy)
    common = dict(learning_rate=algo.learning_rate, n_steps=algo.n_steps, gamma=algo.gamma,
                  gae_lambda=algo.gae_lambda, ent_coef=algo.ent_coef, vf_coef=algo.vf_coef,
                  max_grad_norm=algo.max_grad_norm, policy_kwargs=kw, seed=seed, device=device,
                  verbose=0)
    if algo.algo == "a2c":
        from stable_baselines3 import A2C

        return A2C(pol, env, normalize_advantage=algo.normalize_advantage, **common)
    ppo_kw = dict(batch_size=algo.rollout_steps // algo.n_minibatches, n_epochs=algo.n_epochs,
                  clip_range=algo.clip_range, clip_range_vf=algo.clip_range_vf,
                  normalize_advantage=algo.normalize_advantage, target_kl=algo.target_kl)
    if policy.recurrence in ("gru", "srnn"):
        from sb3_contrib import RecurrentPPO

        return RecurrentPPO(pol, env, **common, **ppo_kw)
    from stable_baselines3 import PPO

    return PPO(pol, env, **common, **ppo_kw)


def load_model(path: str | os.PathLike, policy: PolicyConfig | str, device: str = "cpu") -> Any:
    """Load a model saved by :func:`train_candidate` (class chosen from the policy config) onto
    ``device`` ("cpu" | "cuda" | "auto") without unpickling anything from the file (it comes from a worker; see :mod:`evonav.rl.safe_load`)."""
    from evonav.rl.safe_load import safe_load

    policy = get_policy_config(policy)
    device = resolve_device(device)
    if policy.algo == "a2c":
        from stable_baselines3 import A2C as cls
    elif policy.recurrence in ("gru", "srnn"):
        from sb3_contrib import RecurrentPPO as cls
    else:
        from stable_baselines3 import PPO as cls
    return safe_load(cls, path, policy, device=device)


# ------------------------------------------------------------------------------------- result


@dataclass
class TrainResult:
    """Outcome and cost of one training.

    Attributes:
        ok: False when the training ended with a failure.
        reward: reward label; reward_kind: "builtin" / "candidate".
        algo, policy: algorithm and policy preset names.
        seed: training seed.
        env_steps: env-steps actually taken (all envs together).
        wall_s, cpu_s: wall-clock and process CPU seconds (all threads) of the training.
        gpu_s: GPU-seconds held (the wall time of a training on a CUDA device, else 0); the
            cost stage prices GPU-hours from it.
        device: torch device used.
        model_path: saved model (None on failure or when not saved).
        outdir: run folder.
        curve: learning curve rows (see :data:`CURVE_COLUMNS`).
        failure: ``{"kind", "message", "env_steps"}`` when ok is False.
    """

    ok: bool
    reward: str
    reward_kind: str
    algo: str
    policy: str
    seed: int
    env_steps: int = 0
    wall_s: float = 0.0
    cpu_s: float = 0.0
    gpu_s: float = 0.0
    device: str = "cpu"
    model_path: str | None = None
    outdir: str | None = None
    curve: list[dict[str, float]] = field(default_factory=list)
    failure: dict[str, Any] | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def steps_per_s(self) -> float:
        return self.env_steps / self.wall_s if self.wall_s > 0 else float("nan")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "TrainResult":
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in known})

    @classmethod
    def failed(cls, kind: str, message: str, *, reward: str = "?", reward_kind: str = "?",
               algo: str = "?", policy: str = "?", seed: int = -1, **kw: Any) -> "TrainResult":
        """A result that records a failure before or outside training (e.g. a crashed worker)."""
        return cls(ok=False, reward=reward, reward_kind=reward_kind, algo=algo, policy=policy,
                   seed=seed, failure={"kind": kind, "message": message, "env_steps": 0}, **kw)


#: Columns of the learning curve table.
CURVE_COLUMNS = ("env_steps", "wall_s", "episodes", "ep_rew_mean", "ep_len_mean", "SR", "CR", "TR")


def _curve_callback(n_rows: int, total: int) -> Any:
    from stable_baselines3.common.callbacks import BaseCallback

    class CurveCallback(BaseCallback):
        """Records finished episodes; emits one curve row every ``interval`` env-steps."""

        def __init__(self) -> None:
            super().__init__()
            self.rows: list[dict[str, float]] = []
            self.interval = max(1, total // max(1, n_rows))
            self._next = self.interval
            self._eps: list[tuple[float, float, str]] = []
            self._t0 = time.perf_counter()

        def _on_step(self) -> bool:
            for info in self.locals.get("infos", ()):
                ep = info.get("episode")
                if ep is not None:
                    self._eps.append((float(ep["r"]), float(ep["l"]), _outcome(info)))
            if self.num_timesteps >= self._next:
                self.flush()
                while self._next <= self.num_timesteps:
                    self._next += self.interval
            return True

        def flush(self) -> None:
            eps = self._eps
            row = {"env_steps": float(self.num_timesteps),
                   "wall_s": round(time.perf_counter() - self._t0, 3),
                   "episodes": float(len(eps))}
            if eps:
                r, l, o = zip(*eps)
                row.update(ep_rew_mean=float(np.mean(r)), ep_len_mean=float(np.mean(l)),
                           SR=o.count("success") / len(o), CR=o.count("collision") / len(o),
                           TR=o.count("timeout") / len(o))
            else:
                row.update(ep_rew_mean=float("nan"), ep_len_mean=float("nan"), SR=float("nan"),
                           CR=float("nan"), TR=float("nan"))
            self.rows.append(row)
            self._eps = []

    return CurveCallback()


def _outcome(info: Mapping[str, Any]) -> str:
    """The episode outcome from the env's final info ("success"/"collision"/"timeout"/"")."""
    for key in ("outcome", "event", "status"):
        v = info.get(key)
        if isinstance(v, str):
            v = v.lower()
            if v in ("success", "reachgoal", "reach_goal", "goal"):
                return "success"
            if v.startswith("collision"):
                return "collision"
            if v in ("timeout", "time_out"):
                return "timeout"
    return ""


def write_curve_csv(path: str | os.PathLike, rows: Sequence[Mapping[str, float]]) -> None:
    """Write curve rows as CSV (columns :data:`CURVE_COLUMNS`)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(CURVE_COLUMNS), extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow(r)
    os.replace(tmp, path)


# -------------------------------------------------------------------------------------- envs

#: ``env_factory(sim_cfg, num_envs, reward, seed) -> VecEnv``.
EnvFactory = Callable[[Any, int, Any, int], Any]


def default_env_factory(sim_cfg: Any, num_envs: int, reward: Any, seed: int) -> Any:
    """The batched simulator ``CrowdNavVecEnv`` with ``reward`` (builtin name or hook)."""
    from evonav.sim.env import CrowdNavVecEnv

    return CrowdNavVecEnv(num_envs, sim_cfg, reward=reward, seed=seed)


#: Per-component bound (m/s) declared to SB3 for an env whose action space is unbounded.
ACTION_BOUND = 10.0


def finite_action_space(venv: Any, bound: float = ACTION_BOUND) -> Any:
    """SB3 needs a finite Box; the simulator's is unbounded like CrowdNav++'s (the world clips
    by norm to v_pref). Declare ``Box(-bound, bound)``: SB3 clips samples per component to it
    before the env's norm clip, which with ``bound`` >> v_pref (1 m/s) changes no action in
    practice. Spaces that are already finite are left alone."""
    from gymnasium import spaces
    from stable_baselines3.common.vec_env import VecEnvWrapper

    sp = venv.action_space
    if not isinstance(sp, spaces.Box) or (np.isfinite(sp.low).all() and np.isfinite(sp.high).all()):
        return venv
    box = spaces.Box(-bound, bound, sp.shape, np.float32)

    class _FiniteActions(VecEnvWrapper):
        def __init__(self, v: Any) -> None:
            super().__init__(v, action_space=box)

        def reset(self) -> Any:
            return self.venv.reset()

        def step_wait(self) -> Any:
            return self.venv.step_wait()

    return _FiniteActions(venv)


def resolve_sim_config(sim_cfg: Any) -> Any:
    """``None`` -> default ``SimConfig``; a mapping (e.g. params.yaml ``sim:``; ``setting`` picks
    the preset) -> ``SimConfig.from_dict``; a ``SimConfig`` is passed through."""
    if sim_cfg is None or isinstance(sim_cfg, Mapping):
        from evonav.sim.config import SimConfig

        return SimConfig.from_dict(dict(sim_cfg or {}))
    return sim_cfg


def training_env_seed(seed: int) -> int:
    """The env's seed for training run ``seed``. The simulator draws each training episode's
    scenario seed from ``SeedSequence(seed)`` inside the training block of the seed manifest,
    so training never sees an evaluation scenario and distinct runs get distinct streams."""
    if seed < 0:
        raise ValueError(f"training seed must be >= 0, got {seed}")
    return int(seed)


def training_sim_config(sim_cfg: Any, algo: AlgoConfig) -> Any:
    """The simulator config the *training* env gets: ``sim_cfg`` with ``timeout_truncates`` on
    when ``algo.bootstrap_timeouts`` (objects without ``replace`` are passed through)."""
    if algo.bootstrap_timeouts and hasattr(sim_cfg, "replace"):
        return sim_cfg.replace(timeout_truncates=True)
    return sim_cfg


def wrap_learner_env(venv: Any, algo: AlgoConfig) -> Any:
    """Wrappers only the learner sees (outside ``VecMonitor``, so logged returns stay raw):
    reward scaling by the running return std when ``algo.normalize_reward``."""
    if not algo.normalize_reward:
        return venv
    from stable_baselines3.common.vec_env import VecNormalize

    return VecNormalize(venv, norm_obs=False, norm_reward=True, gamma=algo.gamma)


def resolve_device(device: str) -> str:
    """"auto" -> "cuda" when CUDA is present, else "cpu"; "cpu" / "cuda" / "cuda:N" as given
    (an explicit "cuda" without CUDA fails in torch with its own clear error)."""
    if not isinstance(device, str) or not (device in ("cpu", "auto") or device.startswith("cuda")):
        raise ValueError(f"device must be 'cpu', 'cuda' or 'auto', got {device!r}")
    if device == "auto":
        import torch

        return "cuda" if torch.cuda.is_available() else "cpu"
    return device


# ------------------------------------------------------------------------------------ training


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
        process* with ``apply_process_limits`` once the env and model are built, just before
        learning starts. Irreversible: only pass it in a dedicated worker process
        (:mod:`evonav.rl.workers` does).
    :param callbacks: extra SB3 callbacks (e.g. :func:`evonav.rl.monitor.make_eval_callback`).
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

    result = TrainResult(ok=True, reward=spec.name, reward_kind=spec.kind, algo=acfg.algo,
                         policy=pcfg.name, seed=int(seed), device=device, outdir=str(outdir),
                         extra={"algo_config": acfg.to_dict(), "policy_config": pcfg.to_dict(),
                                "steps_requested": steps})
    cand_errors = candidate_error_types()
    t0, c0 = time.perf_counter(), time.process_time()
    model = None
    ccb = None
    cb = _curve_callback(curve_rows, steps)
    env = None
    reward: Any = None
    if process_limits is not None:  # before the candidate's module body runs
        result.extra["process_limits"] = _confine(process_limits, outdir=outdir, device=device)
    try:
        try:
            reward = build_reward(spec)
            env = factory(training_sim_config(sim, acfg), acfg.num_envs, reward,
                          training_env_seed(int(seed)))
        except cand_errors as e:  # e.g. the candidate does not load / compile
            _set_failure(result, e, 0)
        else:
            env = wrap_learner_env(wrap_env_for_policy(VecMonitor(finite_action_space(env)),
                                                       pcfg), acfg)
            model = build_model(acfg, pcfg, env, seed=int(seed), device=device)
            model.set_logger(configure(str(outdir / "sb3"), list(log_formats)))
            from evonav.rl.components import component_callback

            ccb = component_callback(reward, steps)  # None unless the reward logs components
            try:
                model.learn(total_timesteps=steps,
                            callback=[cb, *callbacks] + ([ccb] if ccb else []),
                            progress_bar=False)
            except cand_errors as e:
                _set_failure(result, e, int(model.num_timesteps))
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


#: Files a confined training process may still write (model.zip, CSVs, TensorBoard events), MiB.
TRAIN_FSIZE_MB = 2048.0
#: Address space a training process may add on top of the candidate allowance
#: (``SandboxLimits.memory_mb``) for the env, the model and the rollout buffers, MiB.
TRAIN_BASE_MB = 1536.0


def _confine(limits: Any, *, outdir: str | os.PathLike | None = None,
             write_dirs: Sequence[str] = (), device: str = "cpu",
             uid: int | None = None) -> dict[str, Any]:
    """Confine this (worker) process for training with a candidate reward; irreversible.

    The same OS layers as the Stage I candidate processes (:func:`evonav.rewards.confine.confine`),
    in the training profile: writes only beneath ``outdir`` (model, logs) and ``write_dirs``
    (the result file, also the scratch folder of numba functions decorated from now on), threads
    allowed (forks still denied), files up to
    :data:`TRAIN_FSIZE_MB`, 64 spare descriptors, address space = now + ``memory_mb`` +
    :data:`TRAIN_BASE_MB` (none on CUDA, whose driver reserves huge virtual ranges; the GPU
    device files stay readable and writeable). ``uid``: the worker slot's uid when started as
    root (None: keep the uid). Call it before the candidate's source is executed. numba cache
    saves become best-effort (:func:`evonav.rl.jitcache.readonly_jit_cache`): a kernel first
    compiled here stays in memory instead of failing on the read-only ``__pycache__``.

    Returns the :class:`~evonav.rewards.confine.ConfineReport` as a dict.
    """
    from evonav.rewards.confine import confine, gpu_device_files

    lim = _limits_obj(limits) if limits is not None else None
    if lim is None:
        from evonav.rewards.sandbox import SandboxLimits

        lim = SandboxLimits()
    cuda = str(device).startswith("cuda")
    dirs = [str(outdir)] if outdir is not None else []
    dirs += [str(d) for d in write_dirs]
    use_uid = uid if getattr(lim, "drop_privileges", True) else None
    if getattr(lim, "test_skip_ast_check", False):
        from evonav.rewards.validate import disable_checks_for_tests

        disable_checks_for_tests()
    rep = confine(require=str(getattr(lim, "require", "auto")), uid=use_uid, write_dirs=dirs,
                  device_files=gpu_device_files() if cuda else (),
                  memory_mb=None if cuda else float(lim.memory_mb) + TRAIN_BASE_MB,
                  memory_cap_mb=None if cuda else float(lim.memory_cap_mb),
                  fsize_mb=TRAIN_FSIZE_MB, spare_fds=64, allow_threads=True)
    if cuda:
        rep.notes.append("CUDA: no RLIMIT_AS (the driver reserves large virtual ranges)")
    from evonav.rl.jitcache import readonly_jit_cache

    jit = readonly_jit_cache(write_dirs[0] if write_dirs else None)
    rep.notes.append(f"numba cache: saves best-effort (read-only project), new functions cache "
                     f"in {jit['cache_dir']}")
    return rep.to_dict()


def _set_failure(result: TrainResult, err: BaseException, env_steps: int) -> None:
    result.ok = False
    result.failure = {
        "kind": str(getattr(err, "kind", type(err).__name__)),
        "message": str(getattr(err, "message", None) or err),
        "env_steps": int(env_steps),
        "detail": str(getattr(err, "detail", "")
                      or "".join(traceback.format_exception_only(type(err), err)).strip()),
    }


__all__ = [
    "RewardSpec", "as_reward_spec", "build_reward", "candidate_error_types", "AlgoConfig",
    "ALGO_PRESETS", "get_algo_config", "build_model", "load_model", "TrainResult",
    "CURVE_COLUMNS", "train_candidate", "default_env_factory", "resolve_sim_config",
    "training_env_seed", "resolve_device", "write_curve_csv",
]
