"""CARD (Sun et al., 2025) on the crowd-navigation simulator: a Coder / Evaluator loop with
Trajectory Preference Evaluation (TPE), on EvoNav's LLM layer, sandbox, recipe and accounting.

Per iteration ``k < iterations`` (one sample each, cumulative message history):

1. Coder: the model answers the whole history so far; an answer whose code does not load or
   fails the smoke test is sent back with its error (up to ``max_tries`` answers per
   iteration, the repair turns stay in the history); still invalid: the iteration is a failure;
2. Evaluator, TPE (k > 0): every trajectory in the bank is re-scored with the new reward in
   the sandbox; ``accuracy`` = the fraction of successful trajectories whose per-step average
   reward exceeds the maximum per-step average over the failed ones; pass when
   ``accuracy >= threshold``; an empty, all-success or all-failure bank passes
   (:func:`tpe_accuracy`);
3. passed (or k = 0): train in full (Stage III recipe and budget); roll the trained policy out
   deterministically on ``bank_episodes`` scenarios; add those trajectories to the bank; the
   feedback is process feedback (return, length, success rate and each component at
   ``log_points`` points of training) plus trajectory feedback (the eval trajectories with the
   highest and lowest return under the reward, step by step every ``log_interval`` steps);
4. failed TPE: the feedback is the preference text (accuracy, the lowest-scoring success and the
   highest-scoring failure step by step). With ``skip_training_on_tpe_fail`` (default, the
   paper's reading) nothing is trained; otherwise (the released code) it is trained anyway, its
   costs and score are recorded, and its rollouts do not enter the bank.

A candidate is scored by the success rate of its trained policy's rollouts; the best scored one
is handed over as ``best/reward.py``. Resume: one file per finished iteration, training
checkpoints, the bank on disk, and the LLM transcript.
"""

from __future__ import annotations

import math
import pickle
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from evonav.llm import rd_prompts as P
from evonav.runrecord import write_json
from evonav.search import reward_design as rd
from evonav.search.eureka import task_messages


@dataclass(frozen=True)
class CardConfig:
    """iterations; threshold: TPE pass level; bank_episodes: rollouts per trained policy
    (trajectory_num); skip_training_on_tpe_fail; log_points: process-feedback points;
    log_interval: steps between trajectory lines; max_tries: Coder answers per iteration."""

    iterations: int = 10
    threshold: float = 0.8
    bank_episodes: int = 100
    skip_training_on_tpe_fail: bool = True
    log_points: int = 5
    log_interval: int = 10
    max_tries: int = 3

    def __post_init__(self) -> None:
        if self.iterations < 1 or self.bank_episodes < 1 or self.max_tries < 1:
            raise ValueError("card.iterations, bank_episodes and max_tries must be >= 1")
        if not 0.0 <= self.threshold <= 1.0:
            raise ValueError("card.threshold must be in [0, 1]")


def tpe_accuracy(avg: Sequence[float], success: Sequence[bool]) -> float:
    """CARD's TPE rule: the fraction of successful trajectories whose per-step average reward
    ``avg`` is greater than the maximum average over failed ones; 1.0 for an empty,
    all-success or all-failure bank."""
    if len(avg) != len(success):
        raise ValueError("avg and success must have the same length")
    s = [a for a, ok in zip(avg, success) if ok]
    f = [a for a, ok in zip(avg, success) if not ok]
    if not s or not f:
        return 1.0
    worst = max(f)
    return sum(a > worst for a in s) / len(s)


def bank_rollouts(tcfg: rd.TrainingConfig, model_path: str, n: int, folder: Path) -> list[Any]:
    """Deterministic rollouts of a trained policy on the first ``n`` scenarios of CARD's own
    block (``stage3`` manifest from seed offset 50,000: never the test set, not Stage III's
    evaluation scenarios); returns the EpisodeRecords (also pickled to ``folder``)."""
    from evonav.rl.evaluate import evaluate_model, load_policy
    from evonav.rl.train import resolve_sim_config
    from evonav.sim.manifest import make_manifest

    sim = resolve_sim_config(tcfg.sim_dict())
    pol = load_policy(model_path, tcfg.policy, name="card")
    ep, _ = evaluate_model(pol, make_manifest("stage3", n, start=50_000).seeds, sim,
                           human_nums=[tcfg.human_num], keep_records=True,
                           batch_size=tcfg.eval_batch_size)
    recs = list(ep.attrs["records"])
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / "rollouts.pkl", "wb") as f:
        pickle.dump(recs, f)
    return recs


def _traj_text(rec: Any, rewards: np.ndarray, every: int) -> str:
    lines = []
    T = rec.num_steps
    for t in list(range(1, T + 1, max(1, every))) + ([T] if T % max(1, every) != 1 else []):
        p = rec.robot_pos[t]
        dg = float(np.linalg.norm(rec.robot_goal - p))
        hp, hr = rec.human_pos[t], rec.human_radius[t]
        gap = float(np.min(np.linalg.norm(hp - p, axis=1) - rec.robot_radius - hr)) if len(hp) else math.inf
        lines.append(f"  t={t * rec.dt:5.2f}s pos=({p[0]:.2f}, {p[1]:.2f}) to_goal={dg:.2f} "
                     f"min_gap={gap:.2f} reward={float(rewards[t - 1]):.4g}")
    return "\n".join(lines)


class CardSearch:
    """One CARD run in ``outdir`` (see the module docstring). ``train`` / ``rollouts`` /
    ``score`` are injectable for tests (``score(source, records) -> (per-episode reward arrays,
    error)``)."""

    def __init__(self, cfg: CardConfig, tcfg: rd.TrainingConfig, chat: Any, outdir: str | Path,
                 *, checker: Callable | None = None, train: Callable | None = None,
                 rollouts: Callable | None = None, score: Callable | None = None,
                 log: Callable[[str], None] | None = None):
        from evonav.llm.checking import make_checker

        self.cfg, self.tcfg, self.chat = cfg, tcfg, chat
        self.outdir = Path(outdir)
        self.checker = checker or make_checker(smoke=True)
        self.train = train or rd.train_all
        self.rollouts = rollouts or bank_rollouts
        self.score = score or _sandbox_score
        self.log = log or (lambda m: None)
        self.iterations: list[dict[str, Any]] = []
        self.costs: list[dict[str, Any]] = []
        self.bank: list[Any] = []
        self.history: list[tuple[str, str]] = task_messages(P.CARD_SYSTEM.substitute())

    def fingerprint(self) -> dict[str, Any]:
        return {"card": asdict(self.cfg), "training": self.tcfg.fingerprint(),
                "model": self.chat.model}

    # ------------------------------------------------------------------ Coder
    def _code(self, k: int) -> tuple[str, str, str | None, int]:
        """(answer text, source, error, tries): ask, and repair invalid code in the history."""
        err: str | None = None
        text = source = ""
        self._answer_errors: list[str] = []  # every failed answer's error (repairs included)
        for t in range(self.cfg.max_tries):
            (c,) = self.chat.ask(self.history, 1, key=("card", self.tcfg.seed, self.tcfg.setting, k, t),
                                 tags={"stage": self.tcfg.stage, "generation": k,
                                       "operation": "code" if t == 0 else "repair",
                                       "setting": self.tcfg.setting})
            text = c.text
            source, err = rd.prepare(text, self.checker)
            if err is None:
                return text, source, None, t + 1
            self._answer_errors.append(err)
            if t + 1 < self.cfg.max_tries:
                self.history += [("assistant", text),
                                 ("user", P.EXEC_ERROR.substitute(error=err))]
        return text, source, err, self.cfg.max_tries

    # ------------------------------------------------------------------ Evaluator
    def _tpe(self, source: str) -> dict[str, Any]:
        if not self.bank:
            return {"accuracy": 1.0, "passed": True, "n_success": 0, "n_failure": 0}
        rewards, err = self.score(source, self.bank)
        if err is not None:
            return {"error": err, "passed": False}
        avg = [float(np.mean(r)) if len(r) else 0.0 for r in rewards]
        ok = [rec.outcome == "success" for rec in self.bank]
        acc = tpe_accuracy(avg, ok)
        out = {"accuracy": acc, "passed": acc >= self.cfg.threshold, "n_success": sum(ok),
               "n_failure": len(ok) - sum(ok)}
        if sum(ok) and len(ok) - sum(ok):
            s_idx = [i for i in range(len(ok)) if ok[i]]
            f_idx = [i for i in range(len(ok)) if not ok[i]]
            lo = min(s_idx, key=lambda i: avg[i])
            hi = max(f_idx, key=lambda i: avg[i])
            every = self.cfg.log_interval
            out["text_args"] = dict(
                low_avg=f"{avg[lo]:.4g}", low=_traj_text(self.bank[lo], rewards[lo], every),
                high_avg=f"{avg[hi]:.4g}", high=_traj_text(self.bank[hi], rewards[hi], every),
                fail_outcome=self.bank[hi].outcome)
        return out

    def _preference_text(self, tpe: dict[str, Any], trains: bool) -> str:
        return P.CARD_PREFERENCE.substitute(
            n_success=tpe["n_success"], n_failure=tpe["n_failure"],
            accuracy=f"{tpe['accuracy']:.0%}", threshold=f"{self.cfg.threshold:.0%}",
            consequence=("; it is trained anyway, but this is the feedback" if trains
                         else ", so it was not trained"), **tpe["text_args"])

    def _process_text(self, runs: list[Any], recs: list[Any], rewards: list[np.ndarray] | None
                      ) -> str:
        rows = rd.component_rows(runs)
        pts = self.cfg.log_points
        idx = sorted({int(round(q)) for q in np.linspace(0, len(rows) - 1, min(pts, len(rows)))}
                     ) if rows else []
        lines = []
        for r in (rows[i] for i in idx):
            comp = ", ".join(f"{k}={v:.3g}" for k, v in r.items()
                             if k not in ("env_steps", "episodes", "SR", "ep_len", "total"))
            ret = _n(r.get("total", math.nan) * r.get("ep_len", math.nan))
            lines.append(f"- env-step {int(r['env_steps'])}: success={_n(r.get('SR'))} "
                         f"length={_n(r.get('ep_len'))} return~{ret} "
                         f"(per-step reward {_n(r.get('total'))}); per-step components: {comp}")
        traj = "(no evaluation trajectories)"
        if recs and rewards is not None:
            ret = [float(np.sum(x)) for x in rewards]
            b, w = int(np.argmax(ret)), int(np.argmin(ret))
            every = self.cfg.log_interval
            traj = P.CARD_TRAJECTORY.substitute(
                every=every, best_outcome=recs[b].outcome, best_return=f"{ret[b]:.4g}",
                best=_traj_text(recs[b], rewards[b], every), worst_outcome=recs[w].outcome,
                worst_return=f"{ret[w]:.4g}", worst=_traj_text(recs[w], rewards[w], every))
        return P.CARD_PROCESS.substitute(steps=self.tcfg.train_steps, points=pts,
                                         table="\n".join(lines) or "(no training windows)",
                                         rates=rd.rates_line(rd.final_rates(runs)),
                                         trajectories=traj)

    def _iteration(self, k: int) -> dict[str, Any]:
        cid = f"cd-i{k:02d}"
        text, source, err, tries = self._code(k)
        it: dict[str, Any] = {"iteration": k, "id": cid, "response": text, "source": source,
                              "valid": err is None, "tries": tries, "error": err, "tpe": None,
                              "trained": False, "success": None, "rates": {}, "costs": [],
                              "banked": 0, "answer_errors": list(self._answer_errors),
                              **rd.designer_record(text)}
        if err is not None:
            it["feedback"] = P.EXEC_ERROR.substitute(error=err)
            return it
        t0 = time.perf_counter()
        tpe = self._tpe(source) if k > 0 else {"accuracy": 1.0, "passed": True,
                                                "n_success": 0, "n_failure": 0}
        it["tpe_wall_s"] = round(time.perf_counter() - t0, 3)
        it["tpe"] = {x: tpe[x] for x in tpe if x != "text_args"}
        if "error" in tpe:
            it["error"] = tpe["error"]
            it["feedback"] = P.EXEC_ERROR.substitute(error=tpe["error"])
            return it
        train = tpe["passed"] or not self.cfg.skip_training_on_tpe_fail
        if train:
            rdir = self.outdir / "iterations" / f"i{k:02d}"
            runs = self.train(self.tcfg, [(cid, source)], rdir, self.outdir / "checkpoints")[cid]
            it["trained"] = True
            it["costs"] = rd.cost_rows(self.tcfg.stage, k, cid, runs)
            self.costs.extend(it["costs"])
            fail = rd.failure_text(runs)
            if fail is not None:
                it["error"] = fail
                it["feedback"] = P.EXEC_ERROR.substitute(error=fail)
                return it
            t0, c0 = time.perf_counter(), time.process_time()
            recs = self.rollouts(self.tcfg, runs[0].model_path, self.cfg.bank_episodes,
                                 rdir / cid)
            it["rollout_wall_s"] = round(time.perf_counter() - t0, 3)
            it["rollout_cpu_s"] = round(time.process_time() - c0, 3)
            it["success"] = float(np.mean([r.outcome == "success" for r in recs])) if recs else 0.0
            it["train_success"] = rd.training_success(runs)
            it["rates"] = rd.final_rates(runs)
            if tpe["passed"]:
                rewards, serr = self.score(source, recs) if recs else ([], None)
                it["feedback"] = self._process_text(runs, recs, None if serr else rewards)
                self.bank.extend(recs)
                it["banked"] = len(recs)
                self._save_bank(k, recs)
        if not tpe["passed"]:
            it["feedback"] = self._preference_text(tpe, train)
        return it

    # ------------------------------------------------------------------ the loop
    def _path(self, k: int) -> Path:
        return self.outdir / "iterations" / f"i{k:02d}.json"

    def _save_bank(self, k: int, recs: list[Any]) -> None:
        p = self.outdir / "bank" / f"i{k:02d}.pkl"
        p.parent.mkdir(parents=True, exist_ok=True)
        with open(p.with_suffix(".tmp"), "wb") as f:
            pickle.dump(recs, f)
        p.with_suffix(".tmp").replace(p)

    def _load_bank(self, k: int) -> list[Any]:
        with open(self.outdir / "bank" / f"i{k:02d}.pkl", "rb") as f:
            return pickle.load(f)

    def run(self) -> dict[str, Any] | None:
        """Run (or resume) the loop; returns the best scored iteration (None if none)."""
        for k in range(self.cfg.iterations):
            p = self._path(k)
            it = rd.load_json(p)
            if it is not None:
                if it.get("fingerprint") != self.fingerprint():
                    raise ValueError(f"{p} was made with other settings; use a fresh folder")
                self.costs.extend(it.get("costs", []))
                if it.get("banked"):
                    self.bank.extend(self._load_bank(k))
                self.history = [tuple(m) for m in it["history"]]  # type: ignore[misc]
                self.log(f"card iteration {k}: loaded")
            else:
                it = self._iteration(k)
                self.history += [("assistant", it["response"]), ("user", it["feedback"])]
                it["history"] = [list(m) for m in self.history]
                it["fingerprint"] = self.fingerprint()
                write_json(p, it)
                self.log(f"card iteration {k}: tpe={it['tpe']} trained={it['trained']} "
                         f"success={it['success']} error={it['error']}")
            self.iterations.append(it)
        return self.best()

    def best(self) -> dict[str, Any] | None:
        scored = [it for it in self.iterations if it["success"] is not None]
        return max(scored, key=lambda it: (it["success"], -it["iteration"])) if scored else None

    def failures(self) -> tuple[int, list[tuple[str, str]]]:
        """``(answers tried, repairs included; [(id, error text)] of every failure)``: each
        answer of an iteration whose code never passed its check (``cd-iKK-tT``), else the
        iteration's own failure; a reward left untrained because it failed TPE is kind
        ``tpe_failed``."""
        out = []
        for it in self.iterations:
            if it["success"] is not None:
                continue
            errs = it.get("answer_errors") or []
            if not it["valid"] and errs:  # every answer of the iteration failed its check
                out += [(f"{it['id']}-t{t}", e) for t, e in enumerate(errs)]
                continue
            tpe = it["tpe"] or {}
            if it["error"] is None and tpe.get("passed") is False:
                err = (f"tpe_failed: TPE accuracy {tpe.get('accuracy', 0.0):.0%} below the "
                       f"threshold {self.cfg.threshold:.0%}, not trained")
            else:
                err = it["error"] or "not scored"
            out.append((it["id"], err))
        return sum(int(it["tries"]) for it in self.iterations), out

    def history_rows(self) -> list[dict[str, Any]]:
        return [{"iteration": it["iteration"], "id": it["id"], "valid": it["valid"],
                 "tries": it["tries"], "tpe_accuracy": (it["tpe"] or {}).get("accuracy"),
                 "tpe_passed": (it["tpe"] or {}).get("passed"), "trained": it["trained"],
                 "failed": it["success"] is None and it["trained"], "error": it["error"],
                 "success": it["success"], "train_success": it.get("train_success"),
                 **{x: it["rates"].get(x) for x in ("SR", "CR", "TR")}, "banked": it["banked"]}
                for it in self.iterations]


def _n(v: Any) -> str:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return "n/a"
    return "n/a" if not math.isfinite(x) else f"{x:.3g}"


def _sandbox_score(source: str, records: Sequence[Any]) -> tuple[list[np.ndarray], str | None]:
    """Per-step rewards of ``source`` on ``records`` in a sandbox worker (or the error)."""
    from evonav.rewards.sandbox import SandboxPool

    with SandboxPool(workers=1) as pool:
        res = pool.evaluate(source, list(records))
    if not res.ok:
        return [], res.error.feedback()
    return list(res.rewards), None
