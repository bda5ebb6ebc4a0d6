"""Per-training outcomes of fixed reward code, stored once and shared between analyses.

A *recipe* is everything that decides a trained-and-evaluated outcome except the training seed:
the training (algo, policy, simulator and training crowd, K env-steps, crowd schedule, bf16) and
the evaluation (the stage's seed manifest, E episodes, horizon, where outcomes are counted, the
evaluated crowd size H). :func:`recipe_key` hashes it; a measurement is one row per
(reward digest, recipe key, training seed), so the fidelity sweep, the rules-key table and proxy
consistency reuse each other's trainings wherever the code, recipe and seed coincide, whatever
the reward is called.

:class:`OutcomeStore` keeps each row as one small JSON file
``<root>/<recipe key>/<digest>-s<seed>.json`` (a killed run keeps every finished row; two runs
never write the same file) and the recipe itself in ``<root>/<recipe key>/recipe.json``.
:func:`measure_per_seed` trains through the refinement stages' own path
(:func:`evonav.search.refine_rl.default_train`, i.e. :func:`evonav.rl.workers.run_trainings`
with checkpoints, and ``default_evaluate``) only the (reward, seed) pairs the store lacks.

Units: SR, CR, TR fractions of episodes; q = SR - CR in [-1, 1]; NT seconds; CPU and wall
times seconds; env_steps counts of simulator steps over all envs.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import resource
import time
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import pandas as pd

from evonav.search.population import Individual
from evonav.search.refine_config import RefineConfig

#: Columns of one outcome row (one training of one reward under one recipe).
ROW_COLUMNS = ("reward", "digest", "recipe", "seed", "ok", "failure", "SR", "CR", "TR", "NT", "q",
               "episodes", "H", "train_steps", "env_steps", "train_cpu_s", "train_wall_s",
               "eval_cpu_s", "fidelity", "when")


def train_spec(cfg: RefineConfig) -> dict[str, Any]:
    """What decides a training (besides the reward code and the seed)."""
    return json.loads(json.dumps({
        "algo": cfg.algo, "policy": cfg.policy,
        "sim": {**dict(cfg.sim), "human_num": int(cfg.human_nums[0])},
        "steps": int(cfg.train_steps), "crowd": cfg.crowd, "bf16": bool(cfg.train_bf16)},
        sort_keys=True, default=repr))


def recipe_spec(cfg: RefineConfig) -> dict[str, Any]:
    """What decides an outcome besides the reward code and the training seed: the training and
    the evaluation (``cfg.stage``'s seed manifest, E, horizon, outcome horizon, H = the first
    of ``cfg.human_nums``)."""
    ev = {"manifest": cfg.stage, "episodes": int(cfg.eval_episodes), "H": int(cfg.human_nums[0]),
          "horizon_steps": None if cfg.horizon_steps is None else int(cfg.horizon_steps)}
    if cfg.horizon_steps is not None:
        ev["outcome_horizon"] = cfg.outcome_horizon
    return {"train": train_spec(cfg), "eval": ev}


def _hash(d: Mapping[str, Any]) -> str:
    return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:12]


def train_key(cfg: RefineConfig) -> str:
    """12 hex digits of :func:`train_spec` (recipes that differ only in evaluation share it)."""
    return _hash(train_spec(cfg))


def recipe_key(cfg: RefineConfig) -> str:
    """12 hex digits of :func:`recipe_spec`."""
    return _hash(recipe_spec(cfg))


def describe_recipe(cfg: RefineConfig) -> str:
    """A one-line human reading of the recipe."""
    algo = cfg.algo if isinstance(cfg.algo, str) else "custom algo"
    pol = cfg.policy if isinstance(cfg.policy, str) else "custom policy"
    crowd = f"crowd {_crowd_text(cfg.crowd)}" if cfg.crowd else f"train H={cfg.human_nums[0]}"
    hz = ("full-length episodes" if cfg.horizon_steps is None else
          f"horizon {cfg.horizon_steps} (outcomes {cfg.outcome_horizon})")
    return (f"{algo}/{pol}, K={cfg.train_steps:,}, {crowd}; eval {cfg.stage}[0:{cfg.eval_episodes}]"
            f" at H={cfg.human_nums[0]}, {hz}")


def _crowd_text(crowd: Any) -> str:
    """``"5@0% 10@20% 20@40%"`` for a crowd spec of phases (else its repr)."""
    try:
        return " ".join("+".join(f"{h}" for h in ph["humans"]) + f"@{ph['from']}" for ph in crowd)
    except (TypeError, KeyError):
        return repr(crowd)


def per_seed_outcomes(episodes_csv: str | os.PathLike, human_num: int
                      ) -> dict[int, dict[str, float]]:
    """``{training seed: {SR, CR, TR, NT, q, episodes}}`` at crowd size ``human_num`` from an
    evaluation's ``episodes.csv``, with the full-length outcomes where the table has them."""
    from evonav.rl.horizon import outcome_view
    from evonav.sim.metrics import aggregate

    p = Path(episodes_csv)
    if not p.is_file():
        return {}
    ep = outcome_view(pd.read_csv(p))
    if "H" in ep.columns:
        ep = ep[ep["H"] == int(human_num)]
    out = {}
    for s, g in ep.groupby("train_seed"):
        a = aggregate(g)
        out[int(s)] = {"SR": a["SR"], "CR": a["CR"], "TR": a["TR"], "NT": a["NT"],
                       "q": a["SR"] - a["CR"], "episodes": int(a["episodes"])}
    return out


class OutcomeStore:
    """One JSON file per outcome row under ``root`` (see the module docstring)."""

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)

    def path(self, recipe: str, digest: str, seed: int) -> Path:
        return self.root / recipe / f"{digest}-s{int(seed)}.json"

    def has(self, recipe: str, digest: str, seed: int) -> bool:
        return self.path(recipe, digest, seed).is_file()

    def get(self, recipe: str, digest: str, seed: int) -> dict[str, Any]:
        """The stored row of one (recipe, reward digest, seed) (FileNotFoundError if absent)."""
        return json.loads(self.path(recipe, digest, seed).read_text())

    def put(self, row: Mapping[str, Any]) -> Path:
        p = self.path(row["recipe"], row["digest"], row["seed"])
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(json.dumps({k: row.get(k) for k in ROW_COLUMNS}, indent=1, default=float))
        tmp.replace(p)
        return p

    def put_recipe(self, cfg: RefineConfig) -> None:
        """Record the recipe's spec and description beside its rows (once)."""
        p = self.root / recipe_key(cfg) / "recipe.json"
        if not p.is_file():
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text(json.dumps({"key": recipe_key(cfg), "describe": describe_recipe(cfg),
                                     "spec": recipe_spec(cfg)}, indent=1))

    def recipes(self) -> dict[str, dict[str, Any]]:
        out = {}
        for p in sorted(self.root.glob("*/recipe.json")):
            d = json.loads(p.read_text())
            out[d["key"]] = d
        return out

    def rows(self, recipe: str | None = None) -> pd.DataFrame:
        """Every stored row (of one recipe), as a table with :data:`ROW_COLUMNS`."""
        pattern = f"{recipe}/*-s*.json" if recipe else "*/*-s*.json"
        rows = [json.loads(p.read_text()) for p in sorted(self.root.glob(pattern))]
        return pd.DataFrame(rows, columns=list(ROW_COLUMNS))

    def lookup(self, digest: str, recipe: str) -> pd.DataFrame:
        """The rows of one reward (by code digest) under one recipe, one per seed."""
        r = self.rows(recipe)
        return r[r["digest"] == digest].sort_values("seed").reset_index(drop=True)


def _cpu_self() -> float:
    u = resource.getrusage(resource.RUSAGE_SELF)
    return u.ru_utime + u.ru_stime


def measure_per_seed(cfg: RefineConfig, rewards: Mapping[str, str], store: OutcomeStore,
                     runs_root: str | os.PathLike, *, fidelity: str = "",
                     train: Callable | None = None, evaluate: Callable | None = None,
                     reuse: Sequence[OutcomeStore] = (),
                     log: Callable[[str], None] = lambda m: None) -> list[dict[str, Any]]:
    """Train and evaluate every ``{name: source}`` of ``rewards`` at ``cfg`` for each of
    ``cfg.train_seeds`` the store lacks, one reward at a time; store and return the new rows.
    ``reuse``: read-only stores whose rows count as present too (nothing is written to them).

    Trainings go to ``runs_root/<train key>/<id>/seed<k>`` with checkpoints beside them (a
    recipe that differs only in its evaluation reuses them), evaluations to
    ``runs_root/<train key>/eval/<recipe key>/<id>``. A training that fails through the
    candidate is stored as a failed row (the protocol's worst metrics, q = -1); one the
    machinery failed (:func:`evonav.rl.workers.infrastructure_failure`) is not stored, so a
    rerun trains it again. ``train`` / ``evaluate``: injectable for tests."""
    from evonav.rl.evaluate import failed_metrics
    from evonav.rl.tasks import infrastructure_failure
    from evonav.search.refine_rl import default_evaluate, default_train

    train, evaluate = train or default_train, evaluate or default_evaluate
    rkey, tkey = recipe_key(cfg), train_key(cfg)
    store.put_recipe(cfg)
    base = Path(runs_root) / tkey
    h = int(cfg.human_nums[0])
    new = []
    for name, source in rewards.items():
        ind = Individual(id=_slug(name), generation=0, source=source, func_name="compute_reward",
                         operation="initial")
        todo = tuple(s for s in cfg.train_seeds
                     if not any(st.has(rkey, ind.digest, s) for st in (store, *reuse)))
        if not todo:
            continue
        sub = dataclasses.replace(cfg, train_seeds=todo)
        log(f"{fidelity or rkey}: {name} seeds {list(todo)}")
        results = train(sub, [ind], base, base / "checkpoints")[ind.id]
        ok = [r for r in results if r.ok]
        per: dict[int, dict[str, float]] = {}
        eval_cpu = 0.0
        if ok:
            c0 = _cpu_self()
            folder = base / "eval" / rkey / ind.id
            evaluate(sub, ind, ok, folder)
            eval_cpu = _cpu_self() - c0
            per = per_seed_outcomes(folder / "episodes.csv", h)
        for r in results:
            if not r.ok and infrastructure_failure(r.failure):
                log(f"  {name} seed {r.seed}: infrastructure failure, not stored "
                    f"({(r.failure or {}).get('message', '')})")
                continue
            m = per.get(int(r.seed)) if r.ok else None
            if r.ok and m is None:
                log(f"  {name} seed {r.seed}: no evaluated episodes, not stored")
                continue
            if m is None:
                f = failed_metrics()
                m = {"SR": f["SR"], "CR": f["CR"], "TR": f["TR"], "NT": f["NT"],
                     "q": f["SR"] - f["CR"], "episodes": 0}
            row = {"reward": name, "digest": ind.digest, "recipe": rkey, "seed": int(r.seed),
                   "ok": bool(r.ok),
                   "failure": None if r.ok else (r.failure or {}).get("message", "failed"),
                   **m, "H": h, "train_steps": int(cfg.train_steps),
                   "env_steps": int(r.env_steps), "train_cpu_s": float(r.cpu_s),
                   "train_wall_s": float(r.wall_s),
                   "eval_cpu_s": eval_cpu / max(len(ok), 1) if r.ok else 0.0,
                   "fidelity": fidelity, "when": time.strftime("%Y-%m-%dT%H:%M:%S")}
            store.put(row)
            new.append(row)
            log(f"  {name} seed {r.seed}: q={row['q']:.3f} (SR {row['SR']:.2f}, CR "
                f"{row['CR']:.2f}), {row['train_cpu_s']:.0f}+{row['eval_cpu_s']:.0f} CPU-s")
    return new


def _slug(name: str) -> str:
    """A file-name and task-id safe version of a reward name."""
    s = "".join(c if c.isalnum() or c in "_.-" else "_" for c in name)
    return s.lstrip("_.-")[:100] or "reward"


def seed_mean(rows: pd.DataFrame, value: str = "q") -> pd.Series:
    """Mean of ``value`` over seeds per digest (failed seeds count with their stored q)."""
    if rows.empty:
        return pd.Series(dtype=float)
    return rows.groupby("digest")[value].mean()


__all__ = ["ROW_COLUMNS", "OutcomeStore", "describe_recipe", "measure_per_seed",
           "per_seed_outcomes", "recipe_key", "recipe_spec", "seed_mean", "train_key",
           "train_spec"]
