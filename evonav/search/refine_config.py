"""The settings of one training-based refinement stage (Stage II / III) and their mapping from
a params group; :class:`evonav.search.refine.RefineSearch` runs them (importable from
:mod:`evonav.search.refine` as before)."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from typing import Any, Mapping, Sequence

from evonav.rl.defaults import EVAL_BATCH_SIZE
from evonav.search.keep import KeepRule

#: Where Stage II counts an episode's outcome (params ``stage2.outcome_horizon``).
OUTCOME_HORIZONS = ("full", "short")

#: Fields that decide which version a lineage keeps and what is ranked, not how a candidate is
#: trained or evaluated: part of the stage's fingerprint, not of an evaluation's cache key.
SELECTION_FIELDS = ("rounds", "revert_z", "keep_rule", "keep_z", "keep_seed_sd")


@dataclass(frozen=True)
class RefineConfig:
    """One training-based stage.

    stage: "stage2" or "stage3" (names ids, the seed manifest and accounting);
    rounds: G; train_steps: K env-steps per training; algo / policy: presets of
    :mod:`evonav.rl.train` / :mod:`evonav.rl.policies` (or dicts of fields);
    train_seeds: one training per seed and candidate (metrics = mean across seeds);
    eval_episodes: E scenarios of the ``stage`` manifest; horizon_steps: T_short, the short
    evaluation horizon (None = full episodes): PL / ITR / SD are measured over the first T_short
    steps; outcome_horizon: where an episode's outcome (SR / CR / TR / NT and the selection
    score) is counted when horizon_steps is set: "full" (default) = at the full episode length,
    an episode still running at T_short is played on for its outcome
    (:mod:`evonav.rl.horizon`), "short" = at T_short (such an episode is a timeout; the old
    evaluation); human_nums: evaluate at these H; the first one is also the training crowd size
    and feeds the proposer; sim: SimConfig overrides; workers: parallel trainings; timeout_s: per
    training; limits: reward-sandbox limits (dict); seed: root seed of the proposer calls;
    backend: "process" (local worker processes) or "ray" (``pip install 'evonav[ray]'``;
    ray_address None starts a local instance; each training asks for ray_num_cpus CPUs and,
    when CUDA is present, one GPU); keep_rule / keep_z / keep_seed_sd / revert_z: which version
    a lineage keeps after an edit (:mod:`evonav.search.keep`: "paired_se" keeps an edit whose
    paired gain over its parent exceeds keep_z standard errors, training noise keep_seed_sd
    included; "revert_z" the rule before); device: torch device of trainings and evaluation
    ("cpu" | "cuda" | "auto"; not part of the fingerprint); eval_batch_size: env slots stepped
    together in an evaluation (params ``eval.batch_size``; speed only, not part of the
    fingerprint); flat_obs: train on flat observations (:mod:`evonav.rl.flatobs`; speed only, the
    same trained weights; not part of the fingerprint); bf16: bf16 autocast of the attention
    extractor in training (:mod:`evonav.rl.precision`; changes results: in the fingerprint when
    true); crowd: crowd sizes during training (:mod:`evonav.rl.crowd` spec; None = every env at
    ``human_nums[0]``; in the fingerprint when set).
    """

    stage: str = "stage2"
    rounds: int = 2
    train_steps: int = 8000
    algo: Any = "a2c_proxy"
    policy: Any = "proxy_a2c"
    train_seeds: tuple[int, ...] = (0,)
    eval_episodes: int = 50
    horizon_steps: int | None = 100
    outcome_horizon: str = "full"
    human_nums: tuple[int, ...] = (20,)
    sim: dict[str, Any] = field(default_factory=dict)
    workers: int = 2
    timeout_s: float | None = None
    limits: dict[str, Any] = field(default_factory=dict)
    seed: int = 0
    torch_threads: int = 1
    backend: str = "process"
    ray_address: str | None = None
    ray_num_cpus: float = 1.0
    revert_z: float = 1.0
    keep_rule: str = "paired_se"
    keep_z: float = 2.0
    keep_seed_sd: float = 0.0
    device: str = "cpu"
    eval_batch_size: int = EVAL_BATCH_SIZE
    flat_obs: bool = False
    bf16: bool = False
    crowd: Any = None

    def __post_init__(self) -> None:
        from evonav.rl.crowd_schedule import crowd_spec

        object.__setattr__(self, "crowd", crowd_spec(self.crowd, f"{self.stage}.crowd"))
        if self.rounds < 1 or self.train_steps < 1 or self.eval_episodes < 1:
            raise ValueError("rounds, train_steps and eval_episodes must be >= 1")
        if not self.train_seeds or not self.human_nums:
            raise ValueError("train_seeds and human_nums must not be empty")
        if self.backend not in ("process", "ray"):
            raise ValueError(f"backend must be 'process' or 'ray', got {self.backend!r}")
        if self.outcome_horizon not in OUTCOME_HORIZONS:
            raise ValueError(f"{self.stage}.outcome_horizon must be one of {OUTCOME_HORIZONS}, "
                             f"got {self.outcome_horizon!r}")
        if self.horizon_steps is not None and int(self.horizon_steps) < 1:
            raise ValueError(f"{self.stage}.horizon_steps must be >= 1 or null")
        self.keep()  # validates keep_rule / keep_z / keep_seed_sd

    def keep(self) -> KeepRule:
        """The keep rule of the lineages (:mod:`evonav.search.keep`)."""
        return KeepRule(rule=self.keep_rule, keep_z=float(self.keep_z),
                        seed_sd=float(self.keep_seed_sd), revert_z=float(self.revert_z))

    @property
    def full_outcomes(self) -> bool:
        """Whether outcomes are counted at the full episode length past a short horizon."""
        return self.horizon_steps is not None and self.outcome_horizon == "full"

    def fingerprint(self) -> dict[str, Any]:
        """The settings that decide results (where trainings run does not). The keep rule is
        always in it (it changes which versions are refined and ranked); ``outcome_horizon``
        whenever a short horizon is set (it changes the metrics)."""
        d = asdict(self)
        for k in ("workers", "backend", "ray_address", "ray_num_cpus", "device", "eval_batch_size",
                  "flat_obs"):
            d.pop(k)
        if not self.train_bf16:  # absent when off: fingerprints as before the option
            d.pop("bf16")
        if self.crowd is None:
            d.pop("crowd")
        if self.horizon_steps is None:  # full-length evaluation: nothing to count elsewhere
            d.pop("outcome_horizon")
        return json.loads(json.dumps(d, default=repr))

    def eval_fingerprint(self) -> dict[str, Any]:
        """:meth:`fingerprint` less the :data:`SELECTION_FIELDS`: what an evaluation depends on
        (its cache key)."""
        d = self.fingerprint()
        for k in SELECTION_FIELDS:
            d.pop(k, None)
        return d

    def rule_params(self) -> dict[str, Any]:
        """The resolved selection params of the stage group (``keep_rule``, ``keep_z``,
        ``keep_seed_sd``, ``revert_z`` and, with a short horizon, ``outcome_horizon``): filled
        into the stage fingerprint so that a params file without them fingerprints as the
        defaults it runs with."""
        d = {"keep_rule": self.keep_rule, "keep_z": float(self.keep_z),
             "keep_seed_sd": float(self.keep_seed_sd), "revert_z": float(self.revert_z)}
        if self.horizon_steps is not None:
            d["outcome_horizon"] = self.outcome_horizon
        return d

    @property
    def train_bf16(self) -> bool:
        """Whether the trainings run with bf16 autocast (on, and the policy has the attention
        extractor: :func:`evonav.rl.precision.bf16_applies`)."""
        from evonav.rl.precision import bf16_applies

        return bool(self.bf16) and bf16_applies(self.policy)


def config_from_group(params: Mapping[str, Any], stage: str, *, algo: str, policy: str,
                      horizon_steps: int | None, extra_human_nums: Sequence[int] = ()
                      ) -> RefineConfig:
    """Map a params group (``stage2`` / ``stage3``) onto a :class:`RefineConfig`.

    The training crowd size is ``<stage>.human_num`` (default ``eval.human_num``); it comes
    first in ``human_nums``, followed by ``extra_human_nums`` (other evaluated counts).
    ``algo`` / ``policy`` / ``horizon_steps`` are the defaults when the group omits them; the
    keep rule defaults to ``paired_se`` with ``keep_z`` 2 and ``keep_seed_sd`` 0.
    """
    s = params[stage]
    h = int(s.get("human_num") or params.get("eval", {}).get("human_num", 20))
    hs = [h] + [int(x) for x in extra_human_nums if int(x) != h]
    return RefineConfig(stage=stage, rounds=int(s["rounds"]), train_steps=int(s["train_steps"]),
                        algo=s.get("algo", algo), policy=s.get("policy", policy),
                        train_seeds=tuple(int(x) for x in s.get("train_seeds", [0])),
                        eval_episodes=int(s["eval_episodes"]), horizon_steps=horizon_steps,
                        outcome_horizon=str(s.get("outcome_horizon", "full")),
                        human_nums=tuple(hs), sim=dict(params.get("sim") or {}),
                        workers=int(s.get("workers", 2)), timeout_s=s.get("timeout_s"),
                        limits={**(params.get("sandbox") or {}), **(s.get("sandbox") or {})},
                        backend=s.get("backend", "process"), ray_address=s.get("ray_address"),
                        revert_z=float(s.get("revert_z", 1.0)),
                        keep_rule=str(s.get("keep_rule", "paired_se")),
                        keep_z=float(s.get("keep_z", 2.0)),
                        keep_seed_sd=float(s.get("keep_seed_sd", 0.0)),
                        device=str(s.get("device", "cpu")),
                        flat_obs=_flag(s, "flat_obs", stage), bf16=_flag(s, "bf16", stage),
                        crowd=s.get("crowd"),
                        eval_batch_size=int((params.get("eval") or {}).get("batch_size")
                                            or EVAL_BATCH_SIZE),
                        seed=int(params.get("seed", 0)))


def _flag(group: Mapping[str, Any], key: str, where: str) -> bool:
    v = group.get(key, False)
    if not isinstance(v, bool):
        raise ValueError(f"{where}.{key} must be true or false, got {v!r}")
    return v


__all__ = ["OUTCOME_HORIZONS", "SELECTION_FIELDS", "RefineConfig", "config_from_group"]
