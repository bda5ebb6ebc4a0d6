"""What the final-evaluation protocol (:mod:`evonav.rl.protocol`) runs: the methods, the
protocol config built once from params, and the planned runs with their cache keys.

A :class:`Method` is one row family of the main table (a reward and a policy family); a
:class:`ProtocolConfig` holds everything that decides a protocol run (training recipe, seeds,
evaluation, sandbox limits, cache folder). :func:`plan` lists every (method, setting, seed)
:class:`Run` with its reward and its :func:`run_key` = hash of (reward digest, policy config,
recipe, setting, seed, budget, evaluation, limits, :func:`code_digest` of
``evonav/{sim,rl,rewards}``). :func:`config_from_params` / :func:`methods_from_params` build the
config and the methods from params (the ``final_eval`` group on top of its recipe group).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

from evonav.rl.defaults import EVAL_BATCH_SIZE

#: Code whose edits change training or evaluation results (part of every run key).
CODE_PACKAGES = ("sim", "rl", "rewards")


@dataclass(frozen=True)
class Method:
    """One row family of the main table.

    key: file-safe id (``crowdnav``, ``dsrnn``, ``evonav``, ...); label: row name in the table;
    reward: ``"builtin:<name>"`` or ``"file:<path>"`` (``{setting}`` in the path is replaced by
    the row's setting); policy: policy preset (:data:`evonav.rl.policies.POLICY_PRESETS`);
    train_steps: this method's K when it departs from the recipe's (None = the recipe's).
    """

    key: str
    label: str
    reward: str
    policy: str
    train_steps: int | None = None

    def __post_init__(self) -> None:
        if not self.key.replace("_", "").isalnum():
            raise ValueError(f"method key must be letters, digits and _, got {self.key!r}")
        if not (self.reward.startswith("builtin:") or self.reward.startswith("file:")):
            raise ValueError(f"method {self.key}: reward must be 'builtin:<name>' or "
                             f"'file:<path>', got {self.reward!r}")

    def reward_for(self, setting: str) -> tuple[dict[str, Any], str]:
        """``(RewardSpec dict, digest)`` of this method's reward in ``setting``. A file reward
        is read now (its code goes into the task, its SHA-256 into the digest)."""
        if self.reward.startswith("builtin:"):
            name = self.reward[8:]
            return ({"kind": "builtin", "name": name},
                    hashlib.sha256(f"builtin:{name}".encode()).hexdigest()[:16])
        path = Path(self.reward[5:].format(setting=setting))
        if not path.is_file():
            raise FileNotFoundError(f"method {self.key} ({setting}): no reward file {path}; run "
                                    f"the search stage that writes it first")
        src = path.read_text()
        return ({"kind": "candidate", "name": f"{self.key}-{setting}", "source": src},
                hashlib.sha256(src.encode()).hexdigest()[:16])


@dataclass(frozen=True)
class ProtocolConfig:
    """Everything that decides a protocol run (built once from params, see
    :func:`config_from_params`).

    train_seeds: fresh training seeds (disjoint from ``search_seeds``, every training seed the
    searches used); train_steps / algo / train_human_num: the training recipe (K env-steps,
    algorithm preset or dict, crowd size in training); human_nums: evaluated H; episodes: E
    seeds of the ``test`` manifest; sim: SimConfig overrides (the setting is added per row);
    workers / timeout_s / limits / torch_threads: how trainings run (torch_threads also in the
    evaluations); eval_batch_size: env slots stepped together in an evaluation (speed only, not
    part of the cache key); device: torch device of the
    trainings and evaluations ("cpu" | "cuda" | "auto"; not part of the cache key); cache_dir:
    the run cache; preset: params preset name (recorded in every row); flat_obs: train on flat
    observations (:mod:`evonav.rl.flatobs`; speed only, the same trained weights; not part of
    the cache key); bf16: bf16 autocast of the attention extractor in training
    (:mod:`evonav.rl.precision`; changes the trained weights, so part of the cache key when true
    for a policy it applies to); train_crowd: crowd sizes during training
    (:mod:`evonav.rl.crowd` spec; None = every env at ``train_human_num``; part of the recipe and
    the cache key when set).
    """

    train_seeds: tuple[int, ...]
    train_steps: int
    algo: Any
    train_human_num: int
    human_nums: tuple[int, ...]
    episodes: int
    sim: Mapping[str, Any] = field(default_factory=dict)
    search_seeds: tuple[int, ...] = ()
    workers: int = 2
    timeout_s: float | None = None
    limits: Mapping[str, Any] = field(default_factory=dict)
    torch_threads: int = 1
    eval_batch_size: int = EVAL_BATCH_SIZE
    device: str = "cpu"
    cache_dir: str = "runs/final_eval"
    preset: str = "?"
    flat_obs: bool = False
    bf16: bool = False
    train_crowd: Any = None

    def __post_init__(self) -> None:
        from evonav.rl.crowd_schedule import crowd_spec

        object.__setattr__(self, "train_crowd", crowd_spec(self.train_crowd, "final_eval.crowd"))
        if not self.train_seeds or len(set(self.train_seeds)) != len(self.train_seeds):
            raise ValueError(f"final_eval.train_seeds must be distinct and non-empty, got "
                             f"{list(self.train_seeds)}")
        reused = sorted(set(self.train_seeds) & set(self.search_seeds))
        if reused:
            raise ValueError(f"final_eval.train_seeds {reused} were used in the search; the "
                             f"final evaluation needs fresh seeds")
        if self.train_steps < 1 or self.episodes < 1 or not self.human_nums:
            raise ValueError("train_steps and episodes must be >= 1 and human_nums non-empty")

    def recipe(self, method: Method | None = None) -> dict[str, Any]:
        """The training recipe (of ``method``: its own K if it sets one) as recorded in rows
        and run keys."""
        from evonav.rl.train import get_algo_config

        rec = {"algo": get_algo_config(self.algo).to_dict(), "train_steps": self.steps_for(method),
               "train_human_num": int(self.train_human_num)}
        if self.train_crowd is not None:  # absent when unset: keys as before the option
            rec["train_crowd"] = self.train_crowd
        return rec

    def steps_for(self, method: Method | None) -> int:
        return int(method.train_steps if method is not None and method.train_steps
                   else self.train_steps)


def code_digest(root: Path | None = None) -> str:
    """SHA-256 (16 hex) of the sources in :data:`CODE_PACKAGES`."""
    root = root or Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for pkg in CODE_PACKAGES:
        for f in sorted((root / pkg).rglob("*.py")):
            h.update(str(f.relative_to(root)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def run_key(cfg: ProtocolConfig, reward_digest: str, method: Method, setting: str, seed: int,
            code: str) -> str:
    """Cache key of one training + evaluation (16 hex)."""
    from evonav.rl.policies import get_policy_config
    from evonav.rl.precision import bf16_applies

    blob: dict[str, Any] = {"reward": reward_digest, "policy": get_policy_config(method.policy).to_dict(),
            "recipe": cfg.recipe(method), "setting": setting, "seed": int(seed),
            "sim": dict(cfg.sim), "eval": {"episodes": cfg.episodes, "H": list(cfg.human_nums)},
            "limits": dict(cfg.limits), "code": code}
    if cfg.bf16 and bf16_applies(method.policy):  # absent when off: keys as before the option
        blob["bf16"] = True
    return hashlib.sha256(json.dumps(blob, sort_keys=True, default=repr).encode()).hexdigest()[:16]


@dataclass
class Run:
    """One planned run: a method in a setting with a training seed."""

    method: Method
    setting: str
    seed: int
    reward: dict[str, Any]
    digest: str
    key: str
    folder: Path  # cache folder

    @property
    def task_id(self) -> str:
        return f"fe-{self.method.key}-{self.setting}-s{self.seed}-{self.key}"


def plan(cfg: ProtocolConfig, methods: Sequence[Method], settings: Sequence[str]) -> list[Run]:
    """Every (method, setting, seed) run with its reward and cache key."""
    code = code_digest()
    runs = []
    for m in methods:
        for s in settings:
            spec, dig = m.reward_for(s)
            for seed in cfg.train_seeds:
                k = run_key(cfg, dig, m, s, seed, code)
                runs.append(Run(m, s, int(seed), spec, dig, k, Path(cfg.cache_dir) / k))
    return runs


def sim_overrides(cfg: ProtocolConfig, setting: str, human_num: int | None = None
                  ) -> dict[str, Any]:
    """The SimConfig overrides of a run in ``setting`` (``cfg.sim`` plus the setting, and the
    crowd size ``human_num`` when given)."""
    d = {**dict(cfg.sim), "setting": setting}
    if human_num is not None:
        d["human_num"] = int(human_num)
    return d


def search_seeds(params: Mapping[str, Any]) -> tuple[int, ...]:
    """Every training seed a search stage uses (any group's ``train_seeds`` but final_eval's)."""
    seeds: set[int] = set()
    for g, v in params.items():
        if g != "final_eval" and isinstance(v, Mapping) and v.get("train_seeds") is not None:
            seeds.update(int(s) for s in v["train_seeds"])
    return tuple(sorted(seeds))


def config_from_params(params: Mapping[str, Any]) -> ProtocolConfig:
    """``final_eval`` group on top of the recipe group it names (``recipe: stage3``): null
    entries take the recipe's ``train_steps``, ``algo``, ``human_num`` (training crowd),
    ``human_nums``, ``timeout_s``, ``device``, ``flat_obs``, ``bf16`` and ``crowd`` (crowd sizes in
    training, :mod:`evonav.rl.crowd`); ``episodes`` null = ``eval.episodes``,
    the evaluation batch is ``eval.batch_size``; the
    sandbox limits are the top-level ``sandbox`` group under ``final_eval.sandbox``."""
    fe = dict(params["final_eval"])
    rec = dict(params[fe.get("recipe", "stage3")])
    ev = dict(params.get("eval") or {})

    def pick(key: str, rkey: str | None = None, default: Any = None) -> Any:
        v = fe.get(key)
        return v if v is not None else rec.get(rkey or key, default)

    train_h = pick("human_num") or ev.get("human_num", 20)
    return ProtocolConfig(
        train_seeds=tuple(int(s) for s in fe["train_seeds"]),
        train_steps=int(pick("train_steps")), algo=pick("algo", default="ppo_laptop"),
        train_human_num=int(train_h),
        human_nums=tuple(int(h) for h in (pick("human_nums") or [ev.get("human_num", 20)])),
        episodes=int(fe.get("episodes") or ev.get("episodes", 100)),
        sim=dict(params.get("sim") or {}), search_seeds=search_seeds(params),
        workers=int(fe.get("workers", 2)), timeout_s=pick("timeout_s"),
        limits={**(params.get("sandbox") or {}), **(fe.get("sandbox") or {})},
        eval_batch_size=int(ev.get("batch_size") or EVAL_BATCH_SIZE),
        device=str(pick("device", default="cpu")), cache_dir=str(fe.get("cache_dir", "runs/final_eval")),
        preset=str(params.get("preset", "?")),
        flat_obs=_flag(pick("flat_obs", default=False), "flat_obs"),
        bf16=_flag(pick("bf16", default=False), "bf16"), train_crowd=pick("crowd"))


def _flag(v: Any, name: str) -> bool:
    if not isinstance(v, bool):
        raise ValueError(f"{name} must be true or false, got {v!r}")
    return v


def methods_from_params(params: Mapping[str, Any], keys: Sequence[str]) -> list[Method]:
    """The :class:`Method` of each key in ``final_eval.methods`` (policy null = the recipe's)."""
    fe = params["final_eval"]
    table = fe.get("methods") or {}
    default_policy = params[fe.get("recipe", "stage3")].get("policy", "crowdnav_laptop")
    out = []
    for k in keys:
        if k not in table:
            raise KeyError(f"final_eval.methods has no {k!r}; known: {sorted(table)}")
        d = table[k]
        out.append(Method(key=k, label=str(d.get("label", k)), reward=str(d["reward"]),
                          policy=str(d.get("policy") or default_policy),
                          train_steps=int(d["train_steps"]) if d.get("train_steps") else None))
    return out


__all__ = ["Method", "ProtocolConfig", "Run", "CODE_PACKAGES", "plan", "run_key", "code_digest",
           "sim_overrides", "config_from_params", "methods_from_params", "search_seeds"]
