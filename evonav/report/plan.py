"""What a preset costs before it runs (``evonav plan``): per pipeline stage of ``dvc.yaml``, the
trainings, env-steps, evaluation episodes and proposer calls its params schedule, and
**estimates** of CPU-hours, GPU-hours and wall hours from the per-unit rates in
``plan_rates.csv`` (:mod:`evonav.report.plan_rates`; each rate names its source).

Counts are arithmetic on params with the stages' own config builders
(:func:`evonav.search.budget.schedules` for the reward-design searches, the Stage II / III and
final-protocol configs), so they are what the stages schedule: upper bounds where a run can
train less (a Stage II / III version whose code was measured before is not retrained; an invalid
Eureka sample or a CARD iteration that fails TPE trains nothing; a final-evaluation run already
in the cache is not retrained: the plan counts each run once, in the first stage that makes it).
Env-steps are per training rounded up to whole rollouts, as ``costs.csv`` records them.

Estimates: a training on the CPU takes ``env-steps / train_cpu`` CPU-seconds; on a GPU
(``device: cuda``, or ``auto`` on a machine with a GPU) ``env-steps / train_gpu`` seconds of GPU
occupancy and as many CPU-seconds (its simulator and Python loop hold one core). Wall hours
assume the stages run one after another (``dvc repro``), each stage's trainings in waves of
``min(workers, cores)`` at once, evaluations and proposer calls one at a time, plus a fixed
start-up per stage run. The machine is the params group ``machine`` (``cores``, ``gpus``).
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

from evonav.report.plan_model import (COUNTS, HOURS, Acc, Machine, Recipe, StagePlan,
                                      baseline_recipe, final_recipe, llm_kind, refine_recipe,
                                      resolve_device)
from evonav.report.plan_rates import Rates
from evonav.search.budget import METHOD_STAGES, SearchBudget, schedules

#: Every stage of dvc.yaml, in the order ``dvc repro`` may run them (tests check the set).
STAGES = ("system", "baselines_classical", "collect", "stage1", "stage2", "stage3", "eureka", "card",
          "card_trainall", "baselines_learned", "final_evonav", "final_eureka", "final_card",
          "table_main", "ablation", "proxy_consistency", "llm_comparison", "replication",
          "replication_table", "behaviour", "cost", "overview")
#: Stages that run once per simulator setting (DVC ``foreach: ${settings}``).
PER_SETTING = ("collect", "stage1", "stage2", "stage3", "eureka", "card", "card_trainall",
               "final_evonav", "final_eureka", "final_card", "ablation", "proxy_consistency")
#: Stages that run once per replicated method (DVC ``foreach: ${replication.methods}``).
PER_METHOD = ("replication",)

# ----------------------------------------------------------------------------- stages

def _attempts(params: Mapping[str, Any]) -> int:
    """Answers tried per proposal (``llm.max_attempts``)."""
    return int((params.get("llm") or {}).get("max_attempts", 3) or 1)


def _stage1(a: Acc, params: Mapping[str, Any]) -> None:
    """Stage I: no training; (2 references + N + G1 x (N - elites)) candidate scorings on the
    M x N_traj dataset trajectories; calls: the initial request, then per generation one
    reflection and one per offspring (max: every offspring repaired ``max_repairs`` times, every
    answer re-asked ``max_attempts`` times)."""
    s1 = params["stage1"]
    n, g, e = int(s1["population"]), int(s1["generations"]), int(s1.get("elites", 1))
    reps, att = int(s1.get("max_repairs", 2)), _attempts(params)
    m = int(s1.get("scenarios") or params["collect"]["scenarios"])
    trajs = m * int(params["collect"]["trajectories"])
    scorings = 2 + n + g * (n - e)  # the seed and CrowdNav++ references, P(0), the offspring
    a.work(scorings * trajs, "stage1_cpu", int(s1.get("workers", 2)))
    first = (1 if n > 1 else 0) + g * (1 + (n - e))
    most = (1 + (n - 1) * (att - 1) if n > 1 else 0) + g * (1 + (n - e) * (1 + reps) * att)
    a.llm(first, most)
    a.p.notes.append(f"{scorings} candidate scorings on {trajs} trajectories")


def refine(a: Acc, params: Mapping[str, Any], stage: str) -> None:
    """Stage II / III: population x rounds x training seeds trainings, each evaluated."""
    cfg, rec = refine_recipe(params, stage, a.machine)
    s1, s2 = params.get("stage1") or {}, params.get("stage2") or {}
    pop2 = int(s2.get("population") or s1.get("population") or 1)
    pop = pop2 if stage == "stage2" else int(params["stage3"].get("population")
                                              or pop2 * int(s2.get("rounds") or 1))
    seeds = len(cfg.train_seeds)
    for _ in range(cfg.rounds):
        a.train(pop * seeds, cfg.train_steps, rec, cfg.workers)
        a.evaluate(pop * seeds * cfg.eval_episodes * len(cfg.human_nums), rec.policy)
    if stage == "stage3":
        a.evaluate(cfg.eval_episodes, rec.policy)  # the untrained reference
    calls = pop * (cfg.rounds - 1) + (1 if pop * cfg.rounds > 1 else 0)
    a.llm(calls, calls * _attempts(params))
    a.p.notes.append(f"{pop} x {cfg.rounds} rounds x {seeds} seed(s) x K {cfg.train_steps:,} "
                     f"({rec.name()}/{rec.policy}, H {rec.human_num}, {rec.device}); versions "
                     "measured before are not retrained"
                     + ("; crowd schedule: rate at the recipe's H" if cfg.crowd else ""))


def _eureka(a: Acc, params: Mapping[str, Any]) -> None:
    """Eureka: the budget's samples, ``samples`` per iteration (x training seeds trainings, run
    together), iterations one after another; one request (n samples) per iteration."""
    sch = schedules(params)["Eureka"]
    r, rec = baseline_recipe(params, "eureka", a.machine)
    seeds = len(r["train_seeds"] or [0])
    g = dict(params.get("eureka") or {})
    its = int(sch.loop.get("iterations", g.get("iterations", 5)))
    per = int(sch.loop.get("samples", g.get("samples", 16)))
    last = int(sch.loop.get("last_samples", per))
    for i in range(its):
        a.train((last if i == its - 1 else per) * seeds, r["train_steps"], rec, r["workers"] or 2)
    a.llm(its, its)
    a.p.notes.append(f"{SearchBudget(sch.mode, sch.budget_env_steps).label()}: {sch.candidates} "
                     f"samples in {its} iterations")


def _card(a: Acc, params: Mapping[str, Any]) -> None:
    """CARD: one candidate per iteration (x training seeds), iterations one after another, each
    trained policy rolled out ``bank_episodes`` times; one Coder call per iteration (max:
    ``max_tries``)."""
    sch = schedules(params)["CARD"]
    r, rec = baseline_recipe(params, "card", a.machine)
    g = dict(params.get("card") or {})
    seeds, n = len(r["train_seeds"] or [0]), int(sch.loop.get("iterations", g.get("iterations", 10)))
    for _ in range(n):  # one candidate per iteration, iterations one after another
        a.train(seeds, r["train_steps"], rec, r["workers"] or 2)
        a.evaluate(int(g.get("bank_episodes", 100)), rec.policy)
    a.llm(n, n * int(g.get("max_tries", 3)))
    a.p.notes.append(f"{n} iterations (upper bound: an iteration whose reward fails TPE trains "
                     "nothing)")


def _final(a: Acc, params: Mapping[str, Any], keys: Sequence[str], settings: int,
           done: set[str]) -> None:
    """``keys`` of final_eval.methods through the protocol in ``settings`` settings; a method
    already counted by an earlier stage (``done``) is a cache hit."""
    cfg, methods = final_recipe(params, a.machine)
    dev = resolve_device(cfg.device, a.machine)
    algo = cfg.algo
    batch = []
    for k in keys:
        if k in done:
            a.p.notes.append(f"{k}: cache hit (counted in an earlier stage)")
            continue
        done.add(k)
        m = methods[k]
        batch.append((m, cfg.steps_for(m)))
    n_runs = settings * len(cfg.train_seeds)
    a.train_many([(n_runs, steps, Recipe(algo, m.policy, int(cfg.train_human_num), dev,
                                         candidate=m.reward.startswith("file:")))
                  for m, steps in batch], cfg.workers)
    for m, _ in batch:
        a.evaluate(n_runs * cfg.episodes * len(cfg.human_nums), m.policy)


def _ablation(a: Acc, params: Mapping[str, Any]) -> None:
    """Ablation: the R1[0] and R2[0] rows retrained by the final protocol (the CrowdNav++ and
    Full rows are the final stages' runs: cache hits)."""
    rows = list((params.get("ablation") or {}).get("rows") or [])
    cfg, methods = final_recipe(params, a.machine)
    ev = methods["evonav"]
    new = [r for r in rows if r in ("stage1", "stage1_2")]
    rec = Recipe(cfg.algo, ev.policy,
                 int(cfg.train_human_num), resolve_device(cfg.device, a.machine), candidate=True)
    n = len(new) * len(cfg.train_seeds)
    a.train(n, cfg.steps_for(ev), rec, cfg.workers)
    a.evaluate(n * cfg.episodes * len(cfg.human_nums), ev.policy)
    a.p.notes.append("rows crowdnav and full are cache hits; stage1 and stage1_2 share one run "
                     "when R1[0] and R2[0] are the same code")



def _proxy(a: Acc, params: Mapping[str, Any]) -> None:
    """Proxy consistency: the finalists trained unrefined at Stage II and at Stage III fidelity
    (each x its training seeds), evaluated at the training crowd size."""
    from evonav.search.fidelity import fidelity_config

    pc = params["proxy_consistency"]
    from evonav.search.reward_set import FIXED_SETS

    how = str(pc.get("select", "top"))
    if how in FIXED_SETS:
        n = FIXED_SETS[how]
    else:
        n = min(int(pc["finalists"]), int(params["stage1"]["population"]))
    if pc.get("store"):
        a.p.notes.append("proxy_consistency: trainings already in its outcome store or a reuse "
                         "store are read, not trained (an upper bound here)")
    for stage in ("stage2", "stage3"):
        b = pc[stage]
        cfg = fidelity_config(params, stage, train_steps=int(b["train_steps"]),
                              train_seeds=b["train_seeds"], eval_episodes=int(b["eval_episodes"]),
                              workers=pc.get("workers"))
        rec = Recipe(cfg.algo, str(cfg.policy),
                     int(cfg.human_nums[0]), resolve_device(cfg.device, a.machine), candidate=True)
        a.train(n * len(cfg.train_seeds), cfg.train_steps, rec, cfg.workers)
        a.evaluate(n * len(cfg.train_seeds) * cfg.eval_episodes, rec.policy)


def _llm_comparison(a: Acc, params: Mapping[str, Any], done: set[str]) -> None:
    """LLM comparison: per configuration that can run (offline, a transcript, or a base_url),
    the search stages it asks for and its winner through the final protocol in one setting."""
    g = dict(params.get("llm_comparison") or {})
    k = int(g.get("stages", 1))
    for run in g.get("runs") or []:
        over = {key: v for key, v in dict(run).items()
                if key not in ("label", "size", "transcript") and v is not None}
        kind = str(over.get("proposer", "offline"))
        if kind == "openai" and not run.get("transcript") and not over.get("base_url"):
            a.p.notes.append(f"{run.get('label')}: not run (no base_url)")
            continue
        p = {**params, "llm": {**dict(params.get("llm") or {}), **over}}
        before = a.p.llm_calls
        pa = Acc(a.p.stage, a.rates, a.machine, kind)
        _stage1(pa, p)
        for stage in ("stage2", "stage3")[: max(0, k - 1)]:
            refine(pa, p, stage)
        _final(pa, p, ["evonav"], 1, set())  # the run's winner: a new reward, a new run
        for key in COUNTS:
            setattr(a.p, key, getattr(a.p, key) + getattr(pa.p, key))
        a.cpu_s, a.gpu_s = a.cpu_s + pa.cpu_s, a.gpu_s + pa.gpu_s
        a.wall_s += pa.wall_s
        a.p.notes.append(f"{run.get('label')}: {kind}, {k} search stage(s), "
                         f"{a.p.llm_calls - before} proposer calls")
    a.p.notes.append("the CrowdNav++ row is a cache hit")


def _replication(a: Acc, params: Mapping[str, Any]) -> int:
    """Replication: per method of ``replication.methods``, its whole search once per search seed
    (a search seed changes no count), then every winner through the final protocol with one
    training seed, in one setting; the methods' entries one after another. Returns the number of
    entries."""
    from evonav.search.concurrency import concurrency, split_workers

    g = dict(params.get("replication") or {})
    methods = list(g.get("methods") or METHOD_STAGES)
    n = len(g.get("search_seeds") or ())
    cfg, fm = final_recipe(params, a.machine)
    dev = resolve_device(cfg.device, a.machine)
    for m in methods:
        # c searches side by side, each with its share of the workers and cores: one search's
        # counts and CPU n times, its wall once per wave of c
        c = concurrency(params, m, n)
        sp = split_workers(params, c)
        one = Acc(a.p.stage, a.rates, Machine(max(1, a.machine.cores // c), a.machine.gpus),
                  a.proposer)
        one.cpu_s = one.wall_s = 0.0
        for st in METHOD_STAGES[m]:
            if st == "stage1":
                _stage1(one, sp)
            elif st == "eureka":
                _eureka(one, sp)
            elif st == "card":
                _card(one, sp)
            else:
                refine(one, sp, st)
        for key in COUNTS:
            setattr(a.p, key, getattr(a.p, key) + n * getattr(one.p, key))
        a.cpu_s += n * one.cpu_s
        a.gpu_s += n * one.gpu_s
        a.wall_s += math.ceil(n / c) * one.wall_s if n else 0.0
        if c > 1:
            a.p.notes.append(f"{m}: {c} searches side by side")
        meth = fm[m]
        a.train(n, cfg.steps_for(meth), Recipe(cfg.algo, meth.policy, int(cfg.train_human_num), dev,
                                               candidate=True), cfg.workers)
        a.evaluate(n * cfg.episodes * len(cfg.human_nums), meth.policy)
    side = [x for x in a.p.notes if "side by side" in x]
    a.p.notes.clear()  # the searches' own notes, once per seed: replaced by one line
    a.p.notes.extend(side)
    a.p.notes.append(f"{', '.join(methods)}: {n} search seed(s) each (the main search's counts "
                     "per seed), each winner trained once by the final protocol")
    return len(methods)


def _behaviour(a: Acc, params: Mapping[str, Any]) -> None:
    """Behaviour: the classical policies scanned on ``scan`` test episodes (the learned ones are
    read from their recorded final-evaluation episodes)."""
    b = dict(params.get("behaviour") or {})
    fe = dict(params.get("final_eval") or {})
    scan = int(b.get("scan") or fe.get("episodes") or (params.get("eval") or {}).get("episodes", 100))
    classical = [x for x in b.get("policies") or [] if x in ("orca", "orca_frozen", "social_force")]
    a.evaluate(len(classical) * scan, "*", rate="classical_cpu")
    a.p.notes.append("learned policies: their recorded final-evaluation episodes")


def build_plan(params: Mapping[str, Any], rates: Rates | None = None,
               machine: Machine | None = None) -> list[StagePlan]:
    """The plan of every stage of :data:`STAGES` under ``params`` (on ``machine``, default the
    params group ``machine``), with hours estimated from ``rates`` (default the committed file)."""
    rates = rates or Rates.load()
    machine = machine or Machine.from_params(params)
    settings = list(params.get("settings") or ["random"])
    kind, done = llm_kind(params), set()
    out = []
    for st in STAGES:
        a = Acc(st, rates, machine, kind)
        if st == "baselines_classical":
            bc = dict(params.get("baselines_classical") or {})
            n = (len(bc.get("policies") or []) * len(bc.get("settings") or [])
                 * int(params["eval"]["episodes"]))
            a.evaluate(n, "*", rate="classical_cpu")
        elif st == "collect":
            c = params["collect"]
            a.work(int(c["scenarios"]) * int(c["trajectories"]), "collect_cpu")
        elif st == "stage1":
            _stage1(a, params)
        elif st in ("stage2", "stage3"):
            refine(a, params, st)
        elif st == "eureka":
            _eureka(a, params)
        elif st in ("card", "card_trainall"):
            _card(a, params)
        elif st == "baselines_learned":
            _final(a, params, ["crowdnav", "dsrnn"], len(settings), done)
        elif st.startswith("final_"):
            _final(a, params, [st[6:]], 1, done)
        elif st == "ablation":
            _ablation(a, params)
        elif st == "proxy_consistency":
            _proxy(a, params)
        elif st == "llm_comparison":
            _llm_comparison(a, params, done)
        elif st == "behaviour":
            _behaviour(a, params)
        if st in PER_METHOD:
            entries = _replication(a, params)
            out.append(a.done(1))
            out[-1].runs = entries  # the entries differ: summed, not multiplied
            continue
        out.append(a.done(len(settings) if st in PER_SETTING else 1))
    return out


def total(plans: Sequence[StagePlan]) -> StagePlan:
    """The sum of ``plans`` (hours added: the stages run one after another)."""
    t = StagePlan("total", runs=sum(p.runs for p in plans))
    for k in (*COUNTS, *HOURS):
        setattr(t, k, sum(getattr(p, k) for p in plans))
    return t


__all__ = ["STAGES", "PER_SETTING", "PER_METHOD", "Machine", "StagePlan", "build_plan", "total", "refine"]
