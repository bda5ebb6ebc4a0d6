"""``evonav plan``: per-stage counts against a recorded smoke run, the search budget's schedules
and dvc.yaml's stage list; hour estimates from the committed rates; the workstation preset's
size; the CLI's table, JSON and ``--check``."""

from __future__ import annotations

import copy
import csv
import json
import math
from pathlib import Path

import pytest
import yaml

from evonav.cli import main
from evonav.params import PRESETS, load_preset
from evonav.report.plan import PER_METHOD, PER_SETTING, STAGES, build_plan, total
from evonav.report.plan_check import compare, recorded
from evonav.report.plan_model import Machine
from evonav.report.plan_rates import RATES_FILE, Rates
from evonav.search.budget import evonav_schedule, schedules

FIXTURE = Path(__file__).parent / "fixtures" / "plan_smoke_recorded.json"
#: Stages whose plan is exact at smoke (no shared code, no cache hit in the recorded run).
EXACT = ("stage1", "stage2", "stage3", "eureka", "card", "card_trainall", "baselines_learned",
         "final_evonav", "final_eureka", "final_card", "proxy_consistency")


def _by(plans):
    return {p.stage: p for p in plans}


def test_plan_matches_the_recorded_smoke_run():
    """Trainings, env-steps, evaluation episodes and proposer calls of every stage a real smoke
    run recorded (``tests/fixtures/plan_smoke_recorded.json``, read from its costs.csv, tidy.csv
    and ledgers) equal the plan of the params that run used; ablation and the LLM comparison
    may record fewer (their rows shared code with runs already in the cache), never more."""
    fx = json.loads(FIXTURE.read_text())
    rows = compare(build_plan(fx["params"]), fx["recorded"])
    assert {r["stage"] for r in rows} >= set(EXACT)  # the comparison is not vacuous
    checked = {(r["stage"], r["quantity"]) for r in rows}
    assert {("stage2", "trainings"), ("stage3", "env_steps"), ("eureka", "llm_calls"),
            ("final_evonav", "eval_episodes"), ("proxy_consistency", "trainings")} <= checked
    for r in rows:
        if r["stage"] in EXACT:
            assert r["check"] == "=", r
        else:
            assert r["check"] in ("=", "<"), r


def test_plan_check_reads_the_stage_files(tmp_path):
    """The reader behind the comparison: costs.csv rows, tidy.csv run keys (a run listed again
    by a later stage is a cache hit), ledger lines."""
    s2 = tmp_path / "out" / "stage2" / "random"
    s2.mkdir(parents=True)
    (s2 / "run.json").write_text("{}")
    (s2 / "costs.csv").write_text("stage,env_steps,ok\nstage2,400,True\nstage2,400,True\n")
    (s2 / "llm").mkdir()
    (s2 / "llm" / "usage.jsonl").write_text("{}\n{}\n{}\n")
    for stage, keys in (("baselines_learned", ["a", "b"]), ("ablation/random", ["a", "c"])):
        d = tmp_path / "out" / stage
        d.mkdir(parents=True)
        (d / "run.json").write_text("{}")
        with open(d / "tidy.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["run_key", "H", "episodes", "env_steps"])
            for k in keys:
                w.writerows([[k, 5, 2, 1024], [k, 20, 2, 1024]])
    rec = recorded(tmp_path, {"settings": ["random"]})
    assert rec["stage2"] == {"runs": 1, "trainings": 2, "env_steps": 800, "llm_calls": 3}
    assert rec["baselines_learned"]["trainings"] == 2
    assert rec["ablation"] == {"runs": 1, "trainings": 1, "env_steps": 1024, "eval_episodes": 4}


def test_plan_check_flags_more_than_planned(tmp_path, capsys):
    """``evonav plan --check``: a stage that recorded more trainings than its params schedule is
    a plan error (``>``, exit status 1)."""
    s3 = tmp_path / "out" / "stage3" / "random"
    s3.mkdir(parents=True)
    (s3 / "run.json").write_text("{}")
    (s3 / "costs.csv").write_text("env_steps,ok\n" + "1024,True\n" * 5)  # smoke plans 4
    assert main(["plan", "--preset", "smoke", "--check", str(tmp_path)]) == 1
    out = capsys.readouterr().out
    assert "stage3" in out and ">" in out.split("stage3", 1)[1].splitlines()[0]


@pytest.mark.parametrize("name", PRESETS)
def test_plan_uses_the_search_budget_schedules(name):
    """Eureka's and CARD's trainings and env-steps are :func:`schedules`' (per setting), and
    EvoNav's Stage II + III together are its schedule: the plan and the budget agree."""
    p = load_preset(name)
    n = len(p["settings"])
    plans, sch = _by(build_plan(p)), schedules(p)
    for stage, method in (("eureka", "Eureka"), ("card", "CARD"), ("card_trainall", "CARD")):
        assert plans[stage].trainings == n * sch[method].trainings, stage
        assert plans[stage].env_steps == n * sch[method].env_steps, stage
    ev = evonav_schedule(p)
    assert plans["stage2"].env_steps == n * ev.parts["Stage II"]
    assert plans["stage3"].env_steps == n * ev.parts["Stage III"]
    assert plans["stage2"].trainings + plans["stage3"].trainings == n * ev.trainings


def test_plan_counts_follow_the_params():
    """Change a count in the params and the plan moves with it (so a plan that ignores a key
    fails here)."""
    p = load_preset("laptop")
    base = _by(build_plan(p))
    q = copy.deepcopy(p)
    q["stage2"]["rounds"] *= 2
    q["final_eval"]["train_seeds"] = [1000, 1001, 1002, 1003, 1004, 1005]
    q["final_eval"]["episodes"] = 50
    q["settings"] = ["random"]
    q["search"] = {"budget": "published", "budget_env_steps": None}
    got = _by(build_plan(q))
    assert got["stage2"].trainings == base["stage2"].trainings  # 2 x rounds, 1/2 x settings
    n2, g2 = q["stage2"]["population"], q["stage2"]["rounds"]
    assert got["stage2"].llm_calls == n2 * (g2 - 1) + 1  # refinements of N2 x (G2 - 1) rounds + the ranking
    assert got["final_evonav"].trainings == 6 and got["final_evonav"].runs == 1
    assert got["final_evonav"].eval_episodes == 6 * 50 * len(p["final_eval"]["human_nums"])
    e = q["eureka"]
    assert got["eureka"].trainings == e["iterations"] * e["samples"]  # published: the stated counts
    assert got["card"].trainings == q["card"]["iterations"]


def test_plan_covers_every_dvc_stage(repo_root):
    """Every stage of dvc.yaml has a row, and the per-setting ones are dvc's foreach stages."""
    st = yaml.safe_load((repo_root / "dvc.yaml").read_text())["stages"]
    assert set(STAGES) == set(st)
    assert set(PER_SETTING) == {k for k, v in st.items() if v.get("foreach") == "${settings}"}
    assert set(PER_METHOD) == {k for k, v in st.items()
                               if v.get("foreach") == "${replication.methods}"}


def test_laptop_stage3_matches_the_committed_laptop_run(repo_root):
    """The laptop Stage III the committed run recorded (docs/results/laptop/metrics_stage3_*:
    2 x 2 trainings of K3 in whole rollouts) is the plan's, per setting, for the Stage III recipe
    that run used (K3 800,000 of ppo_laptop at 5 humans, before issue 25)."""
    p = load_preset("laptop")
    p["stage3"].update(train_steps=800_000, algo="ppo_laptop", human_num=5, crowd=None)
    plans = _by(build_plan(p))
    for s in ("random", "no_random"):
        m = json.loads((repo_root / "docs" / "results" / "laptop" / f"metrics_stage3_{s}.json").read_text())
        assert plans["stage3"].env_steps // 2 == m["env_steps"] == 3_203_072


@pytest.mark.parametrize("name", PRESETS)
def test_every_preset_has_a_rate_for_everything_it_runs(name):
    """No preset falls back to ``?``: each training recipe, policy and unit has a rate row."""
    rates = Rates.load()
    plans = build_plan(load_preset(name), rates)
    assert not rates.missing, rates.missing
    t = total(plans)
    assert all(math.isfinite(getattr(t, k)) and getattr(t, k) >= 0 for k in ("cpu_h", "gpu_h", "wall_h"))


def test_the_rates_file_names_a_source_and_kind_for_every_rate():
    rows = list(csv.DictReader(open(RATES_FILE, newline="")))
    assert rows and all(r["source"].strip() and r["unit"].strip() for r in rows)
    assert {r["kind"] for r in rows} <= {"measured", "derived", "assumed"}
    assert all(float(r["value"]) >= 0 for r in rows)


def test_gpu_hours_only_where_a_gpu_trains():
    """The paper preset trains at paper width on its GPU (auto), the laptop on its CPU; without
    a GPU the paper's trainings fall back to the CPU rate, which costs far more CPU-hours."""
    p = load_preset("paper")
    gpu = _by(build_plan(p, machine=Machine(16, 1)))
    cpu = _by(build_plan(p, machine=Machine(16, 0)))
    assert gpu["stage3"].gpu_h > 0 and gpu["stage2"].gpu_h == 0  # the proxy stays on the CPU
    assert cpu["stage3"].gpu_h == 0 and cpu["stage3"].cpu_h > 3 * gpu["stage3"].cpu_h
    assert gpu["eureka"].gpu_h > 0 and gpu["card"].gpu_h > 0  # Eureka / CARD on stage3.device
    assert total(build_plan(load_preset("laptop"))).gpu_h == 0


def test_workstation_preset_is_between_laptop_and_paper():
    """One GPU, 16 cores, at most 48 h estimated end to end, 5 final training seeds, and more
    compute than the laptop's, less than the paper's."""
    w = load_preset("workstation")
    assert w["machine"] == {"cores": 16, "gpus": 1}
    assert len(w["final_eval"]["train_seeds"]) == 5
    tw = total(build_plan(w))
    assert tw.wall_h <= 48
    tl, tp = (total(build_plan(load_preset(n))) for n in ("laptop", "paper"))
    assert tl.env_steps < tw.env_steps < tp.env_steps
    assert tl.wall_h < tw.wall_h < tp.wall_h


def test_cli_prints_the_table_with_a_total_labelled_as_estimates(capsys):
    assert main(["plan", "--preset", "smoke"]) == 0
    out = capsys.readouterr().out
    assert "ESTIMATES" in out and "plan_rates.csv" in out
    lines = out.splitlines()
    head = next(i for i, line in enumerate(lines) if line.startswith("stage "))
    for col in ("trainings", "env-steps", "eval episodes", "LLM calls", "CPU-h*", "GPU-h*"):
        assert col in lines[head]
    body = [line.split()[0] for line in lines[head + 2:head + 2 + len(STAGES)]]
    assert body == list(STAGES)
    tot = next(line for line in lines if line.startswith("total "))
    assert tot.split()[2] == str(sum(p.trainings for p in build_plan(load_preset("smoke"))))
    assert "estimated end to end" in out


def test_cli_json_and_params_file(tmp_path, capsys):
    p = load_preset("laptop")
    p["stage3"]["rounds"] = 3
    f = tmp_path / "p.yaml"
    f.write_text(yaml.safe_dump(p))
    assert main(["plan", "--params", str(f), "--json", "--cores", "4"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["machine"] == {"cores": 4, "gpus": 0} and d["params"] == str(f)
    st = {s["stage"]: s for s in d["stages"]}
    assert st["stage3"]["trainings"] == 2 * 2 * 3 * 1  # settings x population x rounds x seeds
    assert d["total"]["env_steps"] == sum(s["env_steps"] for s in d["stages"])
    assert d["rates"] and all(r["source"] for r in d["rates"])


def test_readme_prints_the_current_plans(repo_root):
    """README.md's laptop and paper plans are what `evonav plan` prints for the committed
    presets (regenerate with `.venv/bin/python scripts/update_readme_plans.py`)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("update_readme_plans",
                                                  repo_root / "scripts" / "update_readme_plans.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    text = (repo_root / "README.md").read_text()
    assert mod.updated(text) == text, "README.md plans are stale: run scripts/update_readme_plans.py"
    assert mod.plan_block("paper") in text and mod.plan_block("laptop") in text


def test_replication_prices_concurrent_searches_as_waves():
    """CARD's searches side by side (the default): the same counts and CPU, the wall of
    ceil(n / 2) searches instead of n."""
    p = load_preset("laptop")
    p["replication"] = dict(p["replication"], methods=["card"])
    side = _by(build_plan(p))["replication"]
    p["replication"]["concurrent_searches"] = 1
    serial = _by(build_plan(p))["replication"]
    assert side.trainings == serial.trainings and side.env_steps == serial.env_steps
    assert side.cpu_h == pytest.approx(serial.cpu_h)
    n = len(p["replication"]["search_seeds"])
    final = _by(build_plan(p))["final_card"].wall_h / 3  # about one winner's final training
    search = (serial.wall_h - final) / n  # about one search
    assert side.wall_h == pytest.approx(serial.wall_h - (n - math.ceil(n / 2)) * search, rel=0.15)
    assert any("2 searches side by side" in x for x in side.notes)
