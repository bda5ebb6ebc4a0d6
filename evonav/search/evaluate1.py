"""Stage I evaluation: run candidates in the sandbox on the dataset, then Score1."""

from __future__ import annotations

from typing import Sequence

from evonav.data.dataset import TrajectoryDataset
from evonav.rewards.episodes import EpisodeBatch
from evonav.rewards.sandbox import SandboxPool
from evonav.search.population import Individual
from evonav.search.score1 import RulesConfig, Score1


class DatasetEvaluator:
    """Scores individuals in place: Score1 on ``dataset`` through sandboxed workers.

    The dataset is packed once (:class:`EpisodeBatch`) and sent to each worker once; candidates
    are evaluated in parallel over the pool's workers. A candidate that fails anywhere (load,
    validation, exception, timeout, memory, bad output) gets ``failure`` = its typed error and no
    score; a budget overrun is such a failure ("timeout").
    """

    def __init__(self, dataset: TrajectoryDataset, pool: SandboxPool,
                 rules: RulesConfig = RulesConfig(), budget_s: float | None = None):
        self.dataset = dataset
        self.pool = pool
        self.budget_s = budget_s
        self.batch = EpisodeBatch.from_records(dataset.episodes())
        self.scorer = Score1(dataset.scenario_frames(), rules)

    def __call__(self, individuals: Sequence[Individual]) -> None:
        results = self.pool.evaluate_many([i.source for i in individuals], self.batch, self.budget_s)
        for ind, res in zip(individuals, results):
            ind.seconds, ind.calls = float(res.seconds), int(res.calls)
            if res.error is not None:
                ind.failure = res.error.to_dict()
                continue
            value, per = self.scorer(self.dataset.group(res.rewards))
            ind.score = value
            ind.per_scenario = [round(float(v), 6) for v in per]
