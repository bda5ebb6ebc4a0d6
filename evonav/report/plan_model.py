"""The accounting model of ``evonav plan`` (:mod:`evonav.report.plan`): the machine a preset is
sized for, the recipe of a training, one stage's plan, and the accumulator that turns scheduled
work into counts and estimated seconds with the rates of :mod:`evonav.report.plan_rates`.

Units: env-steps (simulator steps of training), episodes, proposer calls; seconds inside the
accumulator, hours in :class:`StagePlan`. A training on the CPU costs ``env-steps / train_cpu``
CPU-seconds; on a GPU ``env-steps / train_gpu`` seconds of GPU occupancy and as many CPU-seconds
(its simulator and Python loop hold one core). Wall time: trainings in waves of
``min(workers, cores)``, evaluations and proposer calls one at a time, plus a stage's start-up.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, Mapping, Sequence

from evonav.report.plan_rates import Rates
from evonav.search.budget import env_steps_per_training

COUNTS = ("trainings", "env_steps", "eval_episodes", "llm_calls", "llm_calls_max")
HOURS = ("cpu_h", "gpu_h", "wall_h")


@dataclass(frozen=True)
class Machine:
    """The machine a preset is sized for: ``cores`` CPU cores, ``gpus`` GPUs."""

    cores: int = 2
    gpus: int = 0

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> "Machine":
        m = dict(params.get("machine") or {})
        return cls(cores=int(m.get("cores") or 2), gpus=int(m.get("gpus") or 0))


@dataclass(frozen=True)
class Recipe:
    """How one training runs: algorithm (a preset name or a dict of fields) and policy presets,
    training crowd size, device (``cpu`` | ``cuda``, ``auto`` resolved for the machine),
    ``candidate``: the reward is a candidate's code (called through ``GuardedReward`` at every
    env-step; priced at the ``train_cpu_candidate`` rate where one is measured)."""

    algo: Any
    policy: str
    human_num: int
    device: str
    candidate: bool = False

    def name(self) -> str:
        """The algorithm's preset name for the rate lookup (a dict: its ``preset``, else ``*``)."""
        if isinstance(self.algo, str):
            return self.algo
        if isinstance(self.algo, Mapping) and self.algo.get("preset"):
            return str(self.algo["preset"])
        return "*"


@dataclass
class StagePlan:
    """One stage's plan, summed over the settings it runs in (``runs``).

    trainings, env_steps (env-steps of training), eval_episodes (evaluation episodes of trained
    and classical policies), llm_calls (proposer calls when every answer is usable),
    llm_calls_max (when every answer needs every repair the params allow); cpu_h, gpu_h, wall_h:
    estimates in hours; notes: what the counts leave out or assume."""

    stage: str
    runs: int = 1
    trainings: int = 0
    env_steps: int = 0
    eval_episodes: int = 0
    llm_calls: int = 0
    llm_calls_max: int = 0
    cpu_h: float = 0.0
    gpu_h: float = 0.0
    wall_h: float = 0.0
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class Acc:
    """Adds one stage run's work: counts and seconds (converted to hours by :meth:`done`)."""

    def __init__(self, stage: str, rates: Rates, machine: Machine, proposer: str) -> None:
        self.p = StagePlan(stage)
        self.rates, self.machine, self.proposer = rates, machine, proposer
        self.cpu_s = rates.scalar("stage_cpu")
        self.gpu_s = 0.0
        self.wall_s = rates.scalar("stage_wall")

    def train(self, n: int, train_steps: int, rec: Recipe, workers: int) -> None:
        """``n`` trainings of ``train_steps`` env-steps each, started together on ``workers``."""
        self.train_many([(n, train_steps, rec)], workers)

    def train_many(self, items: Sequence[tuple[int, int, Recipe]], workers: int) -> None:
        """Trainings started together on ``workers`` parallel workers: ``(count, train_steps,
        recipe)`` per kind; each takes its K rounded up to whole rollouts of its algorithm.
        Wall: ``ceil(N / w)`` waves of the mean duration, at least the longest training."""
        times: list[tuple[int, float]] = []
        for n, train_steps, rec in items:
            if n <= 0:
                continue
            k = env_steps_per_training(int(train_steps), rec.algo)
            self.p.trainings += n
            self.p.env_steps += n * k
            if rec.device == "cuda":
                t = k / self.rates.train_gpu(rec.name(), rec.policy, rec.human_num)
                self.gpu_s += n * t
            else:
                t = k / self.rates.train_cpu(rec.name(), rec.policy, rec.human_num, rec.candidate)
            self.cpu_s += n * t
            times.append((n, t))
        if not times:
            return
        total_n, total_s = sum(n for n, _ in times), sum(n * t for n, t in times)
        w = max(1, min(int(workers), self.machine.cores, total_n))
        self.wall_s += max(math.ceil(total_n / w) * total_s / total_n, max(t for _, t in times))

    def evaluate(self, episodes: int, policy: str, rate: str = "eval_cpu") -> None:
        """``episodes`` evaluation episodes of ``policy`` (one after another)."""
        if episodes <= 0:
            return
        s = episodes * self.rates.scalar(rate, policy)
        self.p.eval_episodes += episodes
        self.cpu_s += s
        self.wall_s += s

    def work(self, units: float, rate: str, workers: int = 1) -> None:
        """Other CPU work: ``units`` x the ``rate`` row's CPU-seconds, over ``workers``."""
        s = units * self.rates.scalar(rate)
        self.cpu_s += s
        self.wall_s += s / max(1, min(int(workers), self.machine.cores))

    def llm(self, calls: int, calls_max: int, proposer: str | None = None) -> None:
        """Proposer calls (their wall time at the ``llm_call`` rate of the proposer kind)."""
        self.p.llm_calls += int(calls)
        self.p.llm_calls_max += int(calls_max)
        self.wall_s += calls * self.rates.scalar("llm_call", proposer or self.proposer)

    def done(self, runs: int = 1) -> StagePlan:
        """The plan of ``runs`` identical runs of this stage (one per setting)."""
        p = self.p
        for k in COUNTS:
            setattr(p, k, getattr(p, k) * runs)
        p.runs = runs
        p.cpu_h, p.gpu_h, p.wall_h = (runs * s / 3600.0 for s in (self.cpu_s, self.gpu_s, self.wall_s))
        return p


# ----------------------------------------------------------------------------- recipes

def resolve_device(device: Any, machine: Machine) -> str:
    """``cpu`` | ``cuda``: ``auto`` is ``cuda`` on a machine with a GPU."""
    d = str(device or "cpu")
    if d == "auto":
        return "cuda" if machine.gpus > 0 else "cpu"
    return d


def _h(params: Mapping[str, Any], g: Mapping[str, Any]) -> int:
    return int(g.get("human_num") or (params.get("eval") or {}).get("human_num", 20))


def refine_recipe(params: Mapping[str, Any], stage: str, machine: Machine) -> tuple[Any, Recipe]:
    """``(RefineConfig, Recipe)`` of ``stage2`` / ``stage3`` from the stages' own builder."""
    from evonav.search import stage2, stage3

    cfg = (stage2 if stage == "stage2" else stage3).config_from_params(params)
    return cfg, Recipe(cfg.algo, str(cfg.policy), int(cfg.human_nums[0]),
                       resolve_device(cfg.device, machine), candidate=True)


def baseline_recipe(params: Mapping[str, Any], stage: str, machine: Machine) -> tuple[dict, Recipe]:
    """``(recipe keys, Recipe)`` of Eureka / CARD: the method's group over ``stage3``."""
    from evonav.search.reward_design import RECIPE_KEYS

    s3, g = dict(params.get("stage3") or {}), dict(params.get(stage) or {})
    r = {k: g.get(k, s3.get(k)) for k in (*RECIPE_KEYS, "device")}
    return r, Recipe(r["algo"] or "ppo_laptop", str(r["policy"] or "crowdnav_laptop"),
                     _h(params, r), resolve_device(r["device"], machine), candidate=True)


def final_recipe(params: Mapping[str, Any], machine: Machine) -> tuple[Any, Any]:
    """``(ProtocolConfig, methods by key)`` of the final-evaluation protocol."""
    from evonav.rl.protocol_plan import config_from_params, methods_from_params

    cfg = config_from_params(params)
    keys = list((params["final_eval"].get("methods") or {}))
    return cfg, {m.key: m for m in methods_from_params(params, keys)}


def llm_kind(params: Mapping[str, Any]) -> str:
    return str((params.get("llm") or {}).get("proposer", "offline"))



__all__ = ["COUNTS", "HOURS", "Machine", "Recipe", "StagePlan", "Acc", "refine_recipe",
           "baseline_recipe", "final_recipe", "llm_kind", "resolve_device"]
