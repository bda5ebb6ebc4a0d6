"""`dvc repro` on the smoke preset in a temporary copy of the repository (the real pipeline)."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

pytestmark = [pytest.mark.pipeline, pytest.mark.timeout(4800)]  # dvc repro of every stage: minutes (more on a busy machine)


def _run(cmd: list[str], cwd: Path, env: dict, timeout: int = 900) -> subprocess.CompletedProcess:
    r = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, f"{' '.join(cmd)} failed ({r.returncode}):\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return r


@pytest.fixture(scope="module")
def smoke_repo(tmp_path_factory, repo_root: Path):
    """A git repo holding the project's files (tracked + untracked-not-ignored), preset smoke, after `dvc repro`."""
    dst = tmp_path_factory.mktemp("pipeline") / "repo"
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=repo_root,
                           capture_output=True, text=True, check=True).stdout.split("\0")
    for f in filter(None, files):
        src = repo_root / f
        if src.is_file():
            (dst / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / f)
    env = dict(os.environ)
    bindir = str(Path(sys.executable).parent)
    env.update(PATH=bindir + os.pathsep + env.get("PATH", ""), DVC_NO_ANALYTICS="1", EVONAV_ROOT=str(dst),
               GIT_AUTHOR_NAME="t", GIT_AUTHOR_EMAIL="t@t", GIT_COMMITTER_NAME="t", GIT_COMMITTER_EMAIL="t@t")
    _run(["git", "init", "-q"], dst, env)
    _run([sys.executable, "-m", "evonav", "preset", "smoke"], dst, env)
    _run(["git", "add", "-A"], dst, env)
    _run(["git", "commit", "-qm", "smoke"], dst, env)
    _run(["dvc", "repro"], dst, env, timeout=3600)
    return dst, env


def _stages(repo: Path) -> dict:
    """dvc.yaml's stages with ``foreach`` blocks expanded (``name@item``, ``${item}`` filled in);
    each expanded stage also gets ``_base`` (the block's name)."""
    raw = yaml.safe_load((repo / "dvc.yaml").read_text())["stages"]
    params = yaml.safe_load((repo / "params.yaml").read_text())
    out = {}
    for name, st in raw.items():
        if "foreach" not in st:
            out[name] = {**st, "_base": name}
            continue
        var = st["foreach"].strip("${}")
        items = params
        for k in var.split("."):
            items = items[k]
        for item in items:
            text = yaml.safe_dump(st["do"]).replace("${item}", str(item))
            out[f"{name}@{item}"] = {**yaml.safe_load(text), "_base": name}
    return out


def test_every_stage_ran_and_wrote_run_json(smoke_repo):
    repo, _ = smoke_repo
    for name, st in _stages(repo).items():
        for out in st.get("outs", []):
            out = out if isinstance(out, str) else next(iter(out))
            assert (repo / out).exists(), f"stage {name}: missing out {out}"
        outdir = re.search(r"-p outdir (\S+)", st["cmd"]).group(1)
        rec = json.loads((repo / outdir / "run.json").read_text())
        assert rec["status"] == "ok" and rec["preset"] == "smoke", name
        assert rec["params"]["preset"] == "smoke"
        nb = repo / outdir / f"{st['_base']}.ipynb"
        assert nb.exists(), f"stage {name}: executed notebook missing"


def test_up_to_date_after_repro(smoke_repo):
    repo, env = smoke_repo
    r = _run(["dvc", "status"], repo, env)
    assert "up to date" in r.stdout, r.stdout


def test_param_change_reruns_only_dependents(smoke_repo):
    """Changing a param only one stage reads marks only that stage (and nothing upstream) as
    changed, and `dvc params diff` names it."""
    repo, env = smoke_repo
    stages = _stages(repo)
    groups = {n: {p.split(".")[0] for p in st.get("params", []) if isinstance(p, str)}
              for n, st in stages.items()}
    params0 = yaml.safe_load((repo / "params.yaml").read_text())
    only = [(n, g) for n, gs in groups.items() for g in gs
            if sum(g in o for o in groups.values()) == 1 and g not in ("preset", "seed")
            and isinstance(params0.get(g), dict)
            and any(isinstance(v, int) and not isinstance(v, bool) for v in params0[g].values())]
    assert only, "some params group must be read by exactly one stage"
    stage, group = only[0]
    params = yaml.safe_load((repo / "params.yaml").read_text())
    key = next(k for k, v in params[group].items() if isinstance(v, int) and not isinstance(v, bool))
    p2 = yaml.safe_load((repo / "params.yaml").read_text())
    p2[group][key] += 1
    original = (repo / "params.yaml").read_text()
    (repo / "params.yaml").write_text(yaml.safe_dump(p2, sort_keys=False))
    try:
        st = _run(["dvc", "status"], repo, env).stdout
        changed = {line.rstrip(":") for line in st.splitlines() if line and not line[0].isspace()}
        assert stage in changed, st
        assert "system" not in changed and not any(c.startswith("collect") for c in changed), st
        diff = _run(["dvc", "params", "diff"], repo, env).stdout
        assert f"{group}.{key}" in diff, diff
    finally:
        (repo / "params.yaml").write_text(original)


def test_main_table_made_from_held_out_runs(smoke_repo):
    """table_main: the paper's rows in both settings; ours from the protocol's tidy rows (the
    smoke preset searches one setting, so EvoNav w/o random, Eureka and CARD are missing)."""
    import pandas as pd

    repo, _ = smoke_repo
    long = pd.read_csv(repo / "out/table_main/main_table.csv")
    ok = long[long["status"] == "ok"]
    have = set(zip(ok["setting"], ok["method"]))
    for row in [("random", "SF"), ("random", "ORCA"), ("random", "CrowdNav++"), ("random", "DS-RNN"),
                ("random", "EvoNav")]:
        assert row in have, row
    missing = long[long["status"] == "missing"]
    assert {"Eureka", "CARD"} <= set(missing["method"]) and missing["ours"].isna().all()
    assert long["paper"].notna().all()
    tidy = pd.read_csv(repo / "out/baselines_learned/tidy.csv")
    assert tidy["train_seed"].nunique() >= 2 and set(tidy["method"]) == {"crowdnav", "dsrnn"}
    for folder in tidy["run_folder"].unique():
        assert (repo / folder / "episodes.csv").is_file(), folder
    for f in ("main_table.md", "main_table.tex", "bars.png", "bars.pdf"):
        assert (repo / "out/table_main" / f).is_file(), f
    meta = json.loads((repo / "out/stage3/random/best/meta.json").read_text())
    assert {"id", "digest", "score"} <= set(meta)


def test_ablation_smoke_artifacts(smoke_repo):
    """ablation@random: Table 2's four rows from the protocol's runs (schema, run keys, the
    CrowdNav++ / Full runs are the final-evaluation stages' own), files for the report."""
    import pandas as pd

    from evonav.report.ablation import LONG_COLUMNS, ROWS

    repo, _ = smoke_repo
    out = repo / "out/ablation/random"
    for f in ("ablation.csv", "ablation.md", "ablation.tex", "ablation.png", "ablation.pdf",
              "metrics.json", "tidy.csv", "rewards/stage1_best.py", "rewards/stage1_2_best.py"):
        assert (out / f).is_file(), f
    long = pd.read_csv(out / "ablation.csv")
    assert list(long.columns) == list(LONG_COLUMNS)
    assert set(long["label"]) == set(ROWS.values()) and (long["status"] == "ok").all()
    assert long["run_keys"].notna().all() and long["paper"].notna().all()
    tidy = pd.read_csv(out / "tidy.csv")
    fe = pd.concat([pd.read_csv(repo / "out/baselines_learned/tidy.csv"),
                    pd.read_csv(repo / "out/final_evonav/random/tidy.csv")])
    shared = set(tidy[tidy["row"].isin(["crowdnav", "full"])]["run_key"])
    assert shared <= set(fe["run_key"]), "CrowdNav++ / Full rows must be the final stages' runs"
    assert json.loads((repo / "out/ablation_random_metrics.json").read_text())["missing_rows"] == []


def test_proxy_consistency_smoke_artifacts(smoke_repo):
    """proxy_consistency@random: the finalists measured unrefined at both fidelities, the
    statistics of both kinds, the figure and the headline numbers."""
    import pandas as pd

    from evonav.report.proxy import PAIR_COLUMNS, STAT_COLUMNS

    repo, _ = smoke_repo
    out = repo / "out/proxy_consistency/random"
    for f in ("proxy_consistency.csv", "proxy_consistency_stats.csv", "measurements.csv",
              "costs.csv", "proxy_consistency.md", "proxy_consistency.tex",
              "proxy_consistency.png", "proxy_consistency.pdf", "metrics.json"):
        assert (out / f).is_file(), f
    params = yaml.safe_load((repo / "params.yaml").read_text())["proxy_consistency"]
    meas = pd.read_csv(out / "measurements.csv")
    assert set(meas["fidelity"]) == {"stage2", "stage3"}
    assert (meas.groupby("fidelity")["candidate"].nunique() == params["finalists"]).all()
    pairs = pd.read_csv(out / "proxy_consistency.csv", dtype={"pair": str})
    assert list(pairs.columns) == list(PAIR_COLUMNS) and set(pairs["kind"]) == {"unrefined", "as_refined"}
    stats = pd.read_csv(out / "proxy_consistency_stats.csv", dtype={"pair": str})
    assert list(stats.columns) == list(STAT_COLUMNS)
    assert {("unrefined", "12"), ("unrefined", "23")} <= set(zip(stats["kind"], stats["pair"]))
    m = json.loads((repo / "out/proxy_consistency_random_metrics.json").read_text())
    assert "unrefined.rho12" in m and "unrefined.rho23" in m and m["finalists"] == params["finalists"]


@pytest.mark.parametrize("stage,group,key", [("ablation@random", "ablation", "human_num"),
                                             ("proxy_consistency@random", "proxy_consistency", "bootstrap")])
def test_analysis_param_reruns_only_that_analysis(smoke_repo, stage, group, key):
    repo, env = smoke_repo
    original = (repo / "params.yaml").read_text()
    p2 = yaml.safe_load(original)
    p2[group][key] += 1
    (repo / "params.yaml").write_text(yaml.safe_dump(p2, sort_keys=False))
    try:
        st = _run(["dvc", "status"], repo, env).stdout
        changed = {line.rstrip(":") for line in st.splitlines() if line and not line[0].isspace()}
        assert changed == {stage}, st
    finally:
        (repo / "params.yaml").write_text(original)
def test_behaviour_smoke_artifacts(smoke_repo):
    """behaviour: CrowdNav++, EvoNav, ORCA and SF on the same chosen held-out scenarios, each
    with a reason; learned models from the protocol's run folders; figures and metrics."""
    import pandas as pd

    repo, _ = smoke_repo
    out = repo / "out/behaviour"
    t = pd.read_csv(out / "behaviour.csv")
    assert len(t) and set(t["policy"]) == {"crowdnav", "evonav", "orca", "social_force"}
    assert (t["status"] == "ok").all() and t["reason"].notna().all()
    assert t.groupby("seed")["policy"].nunique().eq(4).all() and (t["H"] == 20).all()
    assert t["source"].str.contains("model.zip").sum() == 2 * t["seed"].nunique()
    for f in ("behaviour.md", "behaviour.tex", "behaviour.png", "behaviour.pdf", "behaviour_scan.csv"):
        assert (out / f).is_file(), f
    assert len(list((out / "gifs").glob("*.gif"))) == 4
    m = json.loads((repo / "out/behaviour_metrics.json").read_text())
    assert m["scanned"] == 2 and m["missing"] == [] and "SR.EvoNav" in m


def test_overview_smoke_artifacts(smoke_repo):
    """overview: preset stated first, a section per stage, every embedded figure exists."""
    repo, _ = smoke_repo
    out = repo / "out/overview"
    md = (out / "overview.md").read_text()
    assert md.startswith("# Overview of the pipeline run (smoke preset)")
    titles = re.findall(r"^## (.+)$", md, flags=re.M)
    for t in ("Main table (paper Table 1)", "Stage I (analytical rules), random",
              "Behaviour (trajectory comparison)", "Final evaluation (learned rows, held-out)"):
        assert t in titles, t
    for link in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md):
        assert (out / link).resolve().is_file(), link
    m = json.loads((repo / "out/overview_metrics.json").read_text())
    assert m["preset"] == "smoke" and "behaviour" not in m["sections_missing"]
    assert "table_main" not in m["sections_missing"] and not m["stages_failed"]
    assert (out / "overview.png").is_file() and (out / "overview.ipynb").is_file()


def test_llm_comparison_smoke_artifacts(smoke_repo):
    """llm_comparison (issue 15): the two offline libraries and CrowdNav++, each SR from the
    final protocol; CrowdNav++ is the baselines_learned run (same run keys: a cache hit) and the
    offline-expert search repeats the main Stage I."""
    import pandas as pd

    repo, _ = smoke_repo
    out = repo / "out/llm_comparison"
    t = pd.read_csv(out / "llm_comparison.csv").set_index("label")
    assert list(t.index) == ["offline-expert", "offline-neutral", "CrowdNav++"]
    assert (t["status"] == "ok").all() and t["SR"].notna().all() and (t["preset"] == "smoke").all()
    assert t["sr_source"].str.contains("tidy.csv").all()
    base = pd.read_csv(repo / "out/baselines_learned/tidy.csv")
    keys = set(base[(base["method"] == "crowdnav") & (base["setting"] == "random")]["run_key"])
    assert set(t.loc["CrowdNav++", "sr_source"].split(" runs ")[1].split(",")) == keys
    main = json.loads((repo / "out/stage1/random/population.json").read_text())["candidates"][0]
    assert (out / "runs/offline-expert/winner/reward.py").read_text() == main["source"]
    for f in ("llm_comparison.md", "llm_comparison.tex", "llm_comparison.png", "llm_comparison.pdf"):
        assert (out / f).is_file(), f
    assert (repo / "out/llm_comparison_metrics.json").is_file()


def test_card_trainall_smoke_artifacts(smoke_repo):
    """card_trainall (issue 15): CARD with skip_training_on_tpe_fail false, same files as card."""
    import pandas as pd

    repo, _ = smoke_repo
    m = json.loads((repo / "out/card_trainall/random/metrics.json").read_text())
    assert m["skip_training_on_tpe_fail"] is False
    assert json.loads((repo / "out/card/random/metrics.json").read_text())["skip_training_on_tpe_fail"] is True
    c = pd.read_csv(repo / "out/card_trainall/random/costs.csv")
    assert len(c) == m["trainings"] and {"env_steps", "cpu_s", "gpu_s"} <= set(c.columns)
    assert (repo / "out/card_trainall/random/llm_calls.csv").is_file()


def test_cost_smoke_artifacts(smoke_repo):
    """cost (issue 15): every method part from its recorded files; CPU-only: GPU savings undefined,
    CPU savings computed."""
    import pandas as pd

    repo, _ = smoke_repo
    long = pd.read_csv(repo / "out/cost/cost.csv")
    ok = long[long["status"] == "ok"]
    parts = set(zip(ok["method"], ok["part"]))
    for mp in [("EvoNav", "Stage I"), ("EvoNav", "Stage II"), ("EvoNav", "Stage III"),
               ("EvoNav", "search"), ("EvoNav", "final evaluation"), ("Eureka", "search"),
               ("CARD", "search"), ("CARD (train anyway)", "search"), ("CrowdNav++", "final evaluation")]:
        assert mp in parts, mp
    v = long.set_index(["setting", "method", "part", "quantity"])["value"]
    for method, folder in (("CARD", "card"), ("CARD (train anyway)", "card_trainall"),
                           ("EvoNav", "stage2")):
        part = "Stage II" if method == "EvoNav" else "search"
        c = pd.read_csv(repo / f"out/{folder}/random/costs.csv")
        assert v[("random", method, part, "trainings")] == len(c)
        assert v[("random", method, part, "env_steps")] == c["env_steps"].sum()
    sv = long[(long["part"] == "savings") & (long["quantity"] == "cpu_savings")]
    assert (sv["status"] == "ok").all() and len(sv) == 2
    assert long["paper"].notna().sum() >= 12
    for f in ("cost.md", "cost.tex", "cost.png", "cost.pdf"):
        assert (repo / "out/cost" / f).is_file(), f
    assert (repo / "out/cost_metrics.json").is_file()


def test_replication_smoke_artifacts(smoke_repo):
    """replication@<method>: every search seed searched in its own folder, its winner retrained
    once by the protocol on the test manifest; replication_table beside the main table's seeds."""
    import pandas as pd

    repo, _ = smoke_repo
    params = yaml.safe_load((repo / "params.yaml").read_text())
    g, fe = params["replication"], params["final_eval"]
    for m in g["methods"]:
        t = pd.read_csv(repo / f"out/replication/{m}/replication.csv")
        assert list(t["search_seed"]) == g["search_seeds"] and (t["status"] == "ok").all(), t
        assert (t["train_seed"] == fe["train_seeds"][0]).all() and (t["H"] == 20).all()
        for w, folder in zip(t["winner"], t["run_folder"]):
            assert (repo / w).is_file() and (repo / folder / "episodes.csv").is_file()
        tidy = pd.read_csv(repo / f"out/replication/{m}/final/tidy.csv")
        assert (tidy["manifest"] == f"test[0:{fe['episodes']}]").all()
        # CARD's searches ran side by side in spawned processes (each logs to its folder)
        side = json.loads((repo / f"out/replication/{m}/run.json").read_text())["extra"]
        assert side["concurrent_searches"] == (2 if m == "card" else 1)
        assert all((repo / f"out/replication/{m}/runs/seed{s}/search.log").is_file() == (m == "card")
                   for s in g["search_seeds"])
    rt = pd.read_csv(repo / "out/replication_table/replication_table.csv")
    assert set(rt["method"]) == set(g["methods"])
    assert (rt["search_n"] == len(g["search_seeds"])).all() and (rt["train_n"] >= 1).all()
    md = (repo / "out/overview/overview.md").read_text()
    assert "## Search-level replication (spread over search seeds)" in md


def test_plan_matches_the_recorded_counts(smoke_repo):
    """`evonav plan --check` on the smoke pipeline: every stage's trainings, env-steps, evaluation
    episodes and proposer calls, as its costs.csv / tidy.csv / ledgers recorded them, are the
    plan's; where code can be shared (a Stage II / III version measured before, ablation rows,
    CARD iterations that fail TPE, the LLM comparison's winners) fewer, never more."""
    repo, env = smoke_repo
    r = subprocess.run([sys.executable, "-m", "evonav", "plan", "--check", str(repo), "--json"],
                       cwd=repo, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    rows = json.loads(r.stdout)["check"]
    exact = {"eureka", "baselines_learned", "final_evonav", "final_eureka", "final_card",
             "proxy_consistency"}
    assert {row["stage"] for row in rows} >= exact | {"stage1", "stage2", "stage3", "card"}
    for row in rows:
        ok = ("=",) if row["stage"] in exact or row["quantity"] == "llm_calls" else ("=", "<")
        assert row["check"] in ok, row
