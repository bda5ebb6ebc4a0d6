"""How close can one setting's half of the main table get to a wall-time target on W cores?
Reads a snapshot folder (``docs/results/<preset>``: ``stage_times.csv``, the search stages'
``costs_<stage>_<setting>.csv`` and the final rows' ``tidy_*.csv``) and prints, stage by stage,
what the run measured beside two lower bounds built from the recorded per-training CPU seconds:

    .venv/bin/python benchmarks/half_time.py docs/results/laptop-h20 [--setting no_random]
        [--cores 2] [--target-h 2] [--candidate-speedup 1.21] [--out FILE]

``jobs floor``   trainings are indivisible jobs: the trainings of one search round (Stage III
                 round, Eureka iteration, CARD iteration) run side by side, rounds one after
                 another; each round is packed optimally onto the cores (exhaustive for the few
                 jobs a round holds). This is what the pipeline's scheduler can reach at best.
``2-core floor`` a training could use every core (perfect packing): training CPU / cores.

Both floors add the stage's measured time outside its trainings (start-up, Stage I scoring,
evaluation, writing): ``stage wall - the span its trainings took as run`` (their recorded wall
seconds, packed by round), at least the stage process's own CPU seconds.
``--candidate-speedup S`` divides every candidate-reward training (not CrowdNav++ / DS-RNN)
by S: code changed since the run made candidate rewards cheaper (benchmarks/results/
env_reward_cost.txt: 1.21x on the Stage III winner). Durations are CPU seconds, so a run
measured on a busy machine still gives the floors its own code allows. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from evonav.report.stage_times import serving_setting  # noqa: E402

#: Search stages whose trainings are listed in ``costs_<stage>_<setting>.csv`` with a ``round``.
SEARCH = ("stage2", "stage3", "eureka", "card")
#: Final-protocol stages whose trainings are the unique ``run_key`` rows of their tidy table.
FINAL = ("final_evonav", "final_eureka", "final_card")
#: Rows trained with a built-in reward (no candidate code).
BUILTIN_METHODS = ("crowdnav", "dsrnn")


def pack(durations: list[float], cores: int) -> float:
    """Shortest makespan of independent jobs on ``cores`` identical cores (exhaustive up to 10
    jobs, else longest-processing-time first)."""
    d = sorted((float(x) for x in durations), reverse=True)
    if not d:
        return 0.0
    if len(d) <= cores:
        return d[0]
    if len(d) > 10:
        loads = [0.0] * cores
        for x in d:
            loads[loads.index(min(loads))] += x
        return max(loads)
    best = float("inf")
    for assign in itertools.product(range(cores), repeat=len(d) - 1):
        loads = [d[0]] + [0.0] * (cores - 1)  # the longest job's core fixed: symmetry
        for x, c in zip(d[1:], assign):
            loads[c] += x
        best = min(best, max(loads))
    return best


def stage_jobs(folder: Path, stage: str, setting: str) -> list[tuple[int, float, float, bool]]:
    """(round, CPU seconds, wall seconds, is a candidate reward) of every training a stage recorded."""
    if stage in SEARCH:
        f = folder / f"costs_{stage}_{setting}.csv"
        if not f.is_file():
            return []
        d = pd.read_csv(f)
        return [(int(r), float(c), float(w), True)
                for r, c, w in zip(d["round"], d["cpu_s"], d["wall_s"])]
    if stage in FINAL or stage == "baselines_learned":
        f = folder / f"tidy_{stage}_{setting}.csv" if stage in FINAL else folder / f"tidy_{stage}.csv"
        if not f.is_file():
            return []
        d = pd.read_csv(f)
        d = d[d["setting"] == setting].drop_duplicates("run_key")
        return [(0, float(c), float(w), m not in BUILTIN_METHODS)
                for m, c, w in zip(d["method"], d["train_cpu_s"], d["train_wall_s"])]
    return []


def _span(jobs: list[tuple[int, float]], cores: int) -> float:
    """Rounds one after another, each packed onto ``cores``: (round, duration) pairs."""
    rounds: dict[int, list[float]] = {}
    for r, x in jobs:
        rounds.setdefault(r, []).append(x)
    return sum(pack(v, cores) for v in rounds.values())


def half_table(folder: Path, setting: str, cores: int, speedup: float) -> pd.DataFrame:
    """One row per stage of the half: measured wall, training CPU and the two floors (seconds).

    A stage's time outside its trainings is its wall minus the span its trainings took as run
    (their recorded wall seconds, packed by round), at least the stage process's own CPU."""
    times = pd.read_csv(folder / "stage_times.csv")
    times = times[(times["status"] == "ok") & (times["folder"] != "out/table_main_partial")]
    # a folder that merges settings (snapshot_results.py --merge): this setting's stage runs
    # and the runs of the shared stages (classical, learned baselines, the table) of its half
    times = times[serving_setting(times) == setting]
    rows = []
    for _, t in times.iterrows():
        stage = str(t["stage"])
        jobs = stage_jobs(folder, stage, setting)
        wall = float(t["wall_s"])
        other = wall
        if jobs:
            other = max(float(t["cpu_s"]), wall - _span([(r, w) for r, _, w, _ in jobs], cores))
        cpu = [c / speedup if cand else c for _, c, _, cand in jobs]
        rows.append({"stage": stage, "trainings": len(jobs), "training CPU-s": round(sum(cpu)),
                     "measured wall s": round(wall), "outside trainings s": round(other),
                     "jobs floor s": round(other + _span([(j[0], c) for j, c in zip(jobs, cpu)],
                                                         cores)),
                     f"{cores}-core floor s": round(other + sum(cpu) / cores)})
    return pd.DataFrame(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("--setting", default="no_random")
    ap.add_argument("--cores", type=int, default=2)
    ap.add_argument("--target-h", type=float, default=2.0)
    ap.add_argument("--candidate-speedup", type=float, default=1.0)
    ap.add_argument("--out", type=Path, default=None, help="also append the report here")
    a = ap.parse_args(argv)
    tab = half_table(a.folder, a.setting, a.cores, a.candidate_speedup)
    tot = tab.drop(columns="stage").sum()
    lines = [f"# {a.folder} ({a.setting}), {a.cores} cores, candidate trainings / "
             f"{a.candidate_speedup:g}", tab.to_string(index=False), ""]
    for col in ("measured wall s", "jobs floor s", f"{a.cores}-core floor s"):
        h = tot[col] / 3600
        lines.append(f"{col[:-2]:>16}: {h:.2f} h ({'within' if h <= a.target_h else 'over'} "
                     f"the {a.target_h:g} h target)")
    text = "\n".join(lines)
    print(text)
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        with open(a.out, "a") as f:
            f.write(text + "\n\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
