"""One search budget for every reward-design method (params group ``search``).

A search's compute is counted in **env-steps of policy training** (the simulator steps the
trainings take; Stage I trains nothing and is not counted). A training of K env-steps takes
whole rollouts (``num_envs x n_steps`` of its algorithm), so it takes K rounded up to a whole
number of rollouts (laptop Stage III: 800,000 -> 782 x 1,024 = 800,768); every count here uses
that rounded number, the one ``costs.csv`` records. Two modes:

* ``search.budget: equal`` -- EvoNav (Stage II + Stage III), Eureka and CARD each spend up to the
  same ``search.budget_env_steps``, and each stays within one candidate training of it:
  ``budget - unit < scheduled <= budget``, where ``unit`` is the env-steps of one candidate's
  training (K env-steps x its training seeds).

  - EvoNav is the reference: its schedule is its own params (``stage2`` / ``stage3``:
    population x rounds x training seeds x K, an upper bound, since code already measured is
    not trained again); the budget must hold it within one Stage III training, else a clear
    error says what to change. ``budget_env_steps: null`` = exactly EvoNav's schedule.
  - Eureka keeps its per-training recipe (Stage III's, or the ``eureka`` group's own keys) and
    the count of trainings varies: ``n = budget // unit`` samples in all, asked ``eureka.samples``
    (K) per iteration, ``iterations = ceil(n / K)``, the last iteration asking for the rest
    (``last_samples``) so the count is exactly ``n``. ``eureka.iterations`` is not used.
  - CARD trains at most one candidate per iteration: ``iterations = n = budget // unit``.
    ``card.iterations`` is not used.

* ``search.budget: published`` -- every method keeps the counts its params state (the
  published protocols scaled per preset: ``eureka.iterations`` x ``eureka.samples``,
  ``card.iterations``); ``budget_env_steps`` is then the reference the cost table compares the
  spends with.

A missing ``search`` group reads as ``published`` (the behaviour before the group existed).
Scheduled counts are upper bounds of what a run trains: an invalid Eureka sample or a CARD
iteration whose reward fails TPE (``skip_training_on_tpe_fail``) trains nothing; what each
method actually spent is read from its ``costs.csv`` by the cost table.

Everything here is arithmetic on params (no training, no imports of the trainers); the stages
call it once, at their door, to build their typed configs.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, Mapping

MODES = ("equal", "published")
#: Keys of the ``search`` group.
KEYS = ("budget", "budget_env_steps")
#: The methods a budget is derived for, by the params group that holds each one's loop.
METHODS = {"evonav": "EvoNav", "eureka": "Eureka", "card": "CARD"}

#: The search stages (DVC stage names) that make up each reward-design method's search, in
#: order; the last one writes the winner ``best/reward.py`` (stage ``replication``, the plan).
METHOD_STAGES: dict[str, tuple[str, ...]] = {
    "evonav": ("stage1", "stage2", "stage3"), "eureka": ("eureka",), "card": ("card",)}


@dataclass(frozen=True)
class SearchBudget:
    """mode: ``equal`` | ``published``; env_steps: the budget in env-steps of training (None
    only when ``published`` and not stated)."""

    mode: str = "published"
    env_steps: int | None = None

    def label(self) -> str:
        """How tables name the mode, e.g. ``equal budget (4,480,000 env-steps)``."""
        if self.mode == "equal":
            return f"equal budget ({self.env_steps:,} env-steps)"
        return "published protocols" + (f" (budget {self.env_steps:,} env-steps stated)"
                                        if self.env_steps else "")


@dataclass(frozen=True)
class Schedule:
    """What one method's search may train under a budget.

    method: EvoNav | Eureka | CARD; mode / budget_env_steps: the budget (env-steps);
    unit_env_steps: env-steps of one candidate's training (K x training seeds; EvoNav: Stage
    III's); candidates: candidate trainings scheduled (rewards trained); trainings: training runs
    (candidates x training seeds, the rows of ``costs.csv``); env_steps: their env-steps;
    loop: the method's loop keys this budget sets (empty when its params stand);
    parts: EvoNav's env-steps per stage (``Stage II``, ``Stage III``).
    """

    method: str
    mode: str
    budget_env_steps: int | None
    unit_env_steps: int
    candidates: int
    trainings: int
    env_steps: int
    loop: dict[str, Any] = field(default_factory=dict)
    parts: dict[str, int] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (recorded in a stage's ``metrics.json`` under ``budget``)."""
        return {**asdict(self), "label": SearchBudget(self.mode, self.budget_env_steps).label()}


# ----------------------------------------------------------------------------- params

def _whole(v: Any, name: str) -> int:
    """A positive whole number (an integral float such as 4.48e6 is accepted)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
            or int(v) != v or v < 1:
        raise ValueError(f"{name} must be a positive whole number of env-steps, got {v!r}")
    return int(v)


def search_budget(params: Mapping[str, Any]) -> SearchBudget:
    """The validated ``search`` group (a missing group = ``published``, no budget stated).

    Raises:
        ValueError: an unknown key or mode, or a budget that is not a positive whole number.
    """
    g = params.get("search")
    if g is None:
        return SearchBudget()
    if not isinstance(g, Mapping):
        raise ValueError(f"params 'search' must be a mapping with keys {list(KEYS)}, got {g!r}")
    unknown = sorted(set(g) - set(KEYS))
    if unknown:
        raise ValueError(f"search: unknown keys {unknown}; known: {list(KEYS)}")
    mode = g.get("budget", "published")
    if mode not in MODES:
        raise ValueError(f"search.budget must be one of {list(MODES)}, got {mode!r}")
    raw = g.get("budget_env_steps")
    steps = None if raw is None else _whole(raw, "search.budget_env_steps")
    if steps is None and mode == "equal":
        steps = evonav_schedule(params).env_steps
    return SearchBudget(mode, steps)


def _seeds(g: Mapping[str, Any]) -> int:
    return len(g.get("train_seeds") or [0])


def env_steps_per_training(train_steps: int, algo: Any) -> int:
    """The env-steps a training of ``train_steps`` takes with ``algo`` (a preset name or dict):
    ``train_steps`` rounded up to whole rollouts of ``num_envs x n_steps``."""
    from evonav.rl.algo import get_algo_config

    r = get_algo_config(algo).rollout_steps
    return -(-int(train_steps) // r) * r


def _recipe(params: Mapping[str, Any], group: str) -> tuple[int, int]:
    """(env-steps of one training, training seeds) of one candidate of ``group`` (its keys over
    ``stage3``'s, as :func:`evonav.search.reward_design.training_config` reads them)."""
    s3, g = dict(params.get("stage3") or {}), dict(params.get(group) or {})
    k = g.get("train_steps", s3.get("train_steps"))
    seeds = g.get("train_seeds", s3.get("train_seeds"))
    algo = g.get("algo", s3.get("algo")) or "ppo_laptop"
    return env_steps_per_training(_whole(k, f"{group}.train_steps"), algo), len(seeds or [0])


# ----------------------------------------------------------------------------- schedules

def evonav_schedule(params: Mapping[str, Any], budget: SearchBudget | None = None) -> Schedule:
    """EvoNav's Stage II + III schedule from its params: per stage, population x rounds x
    training seeds trainings of K env-steps (rounded up to whole rollouts of the stage's
    algorithm; ``stage2.population`` null = ``stage1.population``; ``stage3.population`` null =
    every Stage II version, population x rounds)."""
    s1, s2, s3 = (dict(params.get(g) or {}) for g in ("stage1", "stage2", "stage3"))
    pop2 = int(s2.get("population") or s1.get("population") or 1)
    pop3 = int(s3.get("population") or pop2 * int(s2.get("rounds") or 1))
    parts, cands, runs, unit = {}, 0, 0, 0
    for name, key, g, pop, algo in (("Stage II", "stage2", s2, pop2, "a2c_proxy"),
                                    ("Stage III", "stage3", s3, pop3, "ppo_laptop")):
        c = pop * int(g.get("rounds") or 1)
        k = env_steps_per_training(_whole(g.get("train_steps"), f"{key}.train_steps"),
                                   g.get("algo") or algo)
        parts[name] = c * _seeds(g) * k
        cands, runs, unit = cands + c, runs + c * _seeds(g), k * _seeds(g)
    b = budget or SearchBudget()
    return Schedule("EvoNav", b.mode, b.env_steps, unit, cands, runs, sum(parts.values()),
                    parts=parts)


def check_evonav(params: Mapping[str, Any]) -> Schedule | None:
    """EvoNav's schedule under the params' budget; in ``equal`` mode it must spend at most the
    budget and within one Stage III training of it. ``published`` with params that name no
    full Stage II + III schedule (e.g. a test's partial params): None.

    Raises:
        ValueError: the budget does not hold EvoNav's schedule, with what to change."""
    b = search_budget(params)
    if b.mode == "published":
        try:
            return evonav_schedule(params, b)
        except (ValueError, TypeError):
            return None
    s = evonav_schedule(params, b)
    if b.mode == "equal" and not (b.env_steps - s.unit_env_steps < s.env_steps <= b.env_steps):
        raise ValueError(
            f"search.budget equal: EvoNav's Stage II + III schedule is {s.env_steps:,} env-steps "
            f"({', '.join(f'{k} {v:,}' for k, v in s.parts.items())}) but "
            f"search.budget_env_steps is {b.env_steps:,}; EvoNav must spend at most the budget "
            f"and within one Stage III training ({s.unit_env_steps:,} env-steps) of it. Set "
            f"search.budget_env_steps to {s.env_steps:,} (or null = EvoNav's schedule), or change "
            f"stage2/stage3 population, rounds or train_steps")
    return s


def _count(b: SearchBudget, unit: int, method: str) -> int:
    n = b.env_steps // unit
    if n < 1:
        raise ValueError(f"search.budget_env_steps {b.env_steps:,} is less than one {method} "
                         f"training ({unit:,} env-steps = K x training seeds)")
    return n


def eureka_schedule(params: Mapping[str, Any]) -> Schedule:
    """Eureka's schedule: ``equal``: ``n = budget // unit`` samples, ``eureka.samples`` per
    iteration, the last iteration the rest; ``published``: ``eureka.iterations`` x
    ``eureka.samples``."""
    b = search_budget(params)
    g = dict(params.get("eureka") or {})
    k, seeds = _recipe(params, "eureka")
    unit, per_it = k * seeds, int(g.get("samples", 16))
    if per_it < 1:
        raise ValueError(f"eureka.samples must be >= 1, got {per_it}")
    if b.mode == "published":
        n, loop = int(g.get("iterations", 5)) * per_it, {}
    else:
        n = _count(b, unit, "Eureka")
        per_it = min(per_it, n)
        its = math.ceil(n / per_it)
        last = n - (its - 1) * per_it
        loop = {"iterations": its, "samples": per_it,
                **({"last_samples": last} if last != per_it else {})}
    return Schedule("Eureka", b.mode, b.env_steps, unit, n, n * seeds, n * unit, loop)


def card_schedule(params: Mapping[str, Any]) -> Schedule:
    """CARD's schedule: one candidate per iteration; ``equal``: ``iterations = budget //
    unit``; ``published``: ``card.iterations``."""
    b = search_budget(params)
    k, seeds = _recipe(params, "card")
    unit = k * seeds
    if b.mode == "published":
        n, loop = int((params.get("card") or {}).get("iterations", 10)), {}
    else:
        n = _count(b, unit, "CARD")
        loop = {"iterations": n}
    return Schedule("CARD", b.mode, b.env_steps, unit, n, n * seeds, n * unit, loop)


def schedules(params: Mapping[str, Any], mode: str | None = None) -> dict[str, Schedule]:
    """``{EvoNav, Eureka, CARD: Schedule}`` under the params' budget, or under ``mode`` (the
    same budget, the other reading). EvoNav's equal-budget check is not applied here."""
    if mode is not None:
        if mode not in MODES:
            raise ValueError(f"search.budget must be one of {list(MODES)}, got {mode!r}")
        b = search_budget(params)
        steps = b.env_steps if b.env_steps is not None else evonav_schedule(params).env_steps
        params = {**params, "search": {"budget": mode, "budget_env_steps": steps}}
    b = search_budget(params)
    return {"EvoNav": evonav_schedule(params, b), "Eureka": eureka_schedule(params),
            "CARD": card_schedule(params)}


__all__ = ["MODES", "METHOD_STAGES", "SearchBudget", "Schedule", "search_budget", "env_steps_per_training", "evonav_schedule",
           "check_evonav", "eureka_schedule", "card_schedule", "schedules"]
