"""Learning diagnostics during training: deterministic evaluation of the current policy every
``every`` env-steps (the SR-vs-env-steps curve), plus what the policy does with its actions.

Each row of :attr:`EvalCurveCallback.rows`::

    env_steps        env-steps taken so far (all envs)
    wall_s           seconds since training started (evaluations excluded)
    cpu_s            CPU seconds of this process since training started (evaluations excluded)
    SR CR TR         deterministic evaluation on the fixed seeds (fractions)
    NT               mean navigation time of the successes (s)
    mean_speed       mean commanded speed ||mean action|| (m/s, before the env's 1 m/s norm
                     clip) over the evaluation's steps, first env slot's episodes
    std              the Gaussian's mean std per action component (m/s)
    train_SR ...     outcome mix of the *training* (stochastic) episodes since the last row

The SB3 logger's own diagnostics (explained variance, entropy, value loss, KL, clip fraction)
are in the run folder's ``sb3/progress.csv``.
"""

from __future__ import annotations

import time
from typing import Any, Sequence

import numpy as np

from evonav.rl.defaults import EVAL_BATCH_SIZE


def policy_std(model: Any) -> float:
    """Mean std (m/s) of a diagonal-Gaussian SB3 policy (NaN for other distributions)."""
    log_std = getattr(model.policy, "log_std", None)
    if log_std is None:
        return float("nan")
    return float(log_std.detach().exp().mean().cpu())


class _SpeedProbe:
    """Wraps an :class:`SB3RobotPolicy`; records the norms of the actions it returns."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.name = inner.name
        self.norms: list[np.ndarray] = []

    def reset(self, world: Any, env_ids: np.ndarray) -> None:
        self.inner.reset(world, env_ids)

    def act(self, world: Any) -> np.ndarray:
        a = self.inner.act(world)
        act = np.asarray(world.active, bool)
        self.norms.append(np.linalg.norm(a[act], axis=1))
        return a


def make_eval_callback(seeds: Sequence[int], sim_cfg: Any, policy_cfg: Any, every: int, *,
                       batch_size: int = EVAL_BATCH_SIZE, verbose: bool = False) -> Any:
    """An SB3 callback evaluating the current policy (deterministic) on ``seeds`` with the
    simulator config ``sim_cfg`` at the first update boundary after every ``every`` env-steps
    (and at the start and the end of training)."""
    from stable_baselines3.common.callbacks import BaseCallback

    from evonav.rl.evaluate import SB3RobotPolicy, evaluate_model
    from evonav.rl.curve import episode_outcome

    class EvalCurveCallback(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.rows: list[dict[str, float]] = []
            self.every = max(1, int(every))
            self._next = 0
            self._t0 = time.perf_counter()
            self._c0 = time.process_time()
            self._eval_s = 0.0
            self._eval_cpu = 0.0
            self._outs: list[str] = []

        def _on_step(self) -> bool:
            for info in self.locals.get("infos", ()):
                if info.get("episode") is not None:
                    self._outs.append(episode_outcome(info))
            return True

        def _on_rollout_start(self) -> None:
            # between updates: the policy evaluated is the one the next rollout uses
            if self.num_timesteps >= self._next:
                self.evaluate()
                while self._next <= self.num_timesteps:
                    self._next += self.every

        def _on_training_end(self) -> None:
            if not self.rows or self.rows[-1]["env_steps"] < self.num_timesteps:
                self.evaluate()

        def evaluate(self) -> dict[str, float]:
            t, c = time.perf_counter(), time.process_time()
            probe = _SpeedProbe(SB3RobotPolicy(self.model, policy_cfg, name="eval"))
            _, summ = evaluate_model(probe, list(seeds), sim_cfg, batch_size=batch_size)
            s = summ.iloc[0]
            norms = np.concatenate(probe.norms) if probe.norms else np.zeros(1)
            o = self._outs
            n = max(1, len(o))
            row = {"env_steps": float(self.num_timesteps),
                   "wall_s": round(time.perf_counter() - self._t0 - self._eval_s, 2),
                   "cpu_s": round(time.process_time() - self._c0 - self._eval_cpu, 2),
                   "SR": float(s["SR"]), "CR": float(s["CR"]), "TR": float(s["TR"]),
                   "NT": float(s["NT"]), "mean_speed": float(norms.mean()),
                   "std": policy_std(self.model), "train_episodes": float(len(o)),
                   "train_SR": o.count("success") / n, "train_CR": o.count("collision") / n,
                   "train_TR": o.count("timeout") / n}
            self._outs = []
            self.rows.append(row)
            self._eval_s += time.perf_counter() - t
            self._eval_cpu += time.process_time() - c
            if verbose:
                print("  ".join(f"{k}={v:.3g}" for k, v in row.items()), flush=True)
            return row

    return EvalCurveCallback()


__all__ = ["make_eval_callback", "policy_std"]
