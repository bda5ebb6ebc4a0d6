"""Write the thin stage notebooks in notebooks/ from one spec (run after editing this file).

Each notebook: a title, a ``parameters``-tagged cell (params_path, outdir), one cell that calls the
stage's library entry point ``evonav.stages.<name>.run(params, outdir)``, then cells showing the
artifact. The library never depends on the notebooks; ``evonav stage <name>`` runs the same code.

    python scripts/make_notebooks.py
"""

from __future__ import annotations

from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

ROOT = Path(__file__).resolve().parents[1]

FINAL_SHOW = ["import pandas as pd\nfrom evonav.rl.protocol import METRICS\n\nsummary = pd.read_csv(result['summary'])\nsummary[['label', 'setting', 'H', 'n_seeds', 'n_failed'] + [c for m in METRICS for c in (m, f'{m}_std')]]", "tidy = pd.read_csv(result['tidy'])\ntidy[['label', 'setting', 'H', 'train_seed', 'ok', 'SR', 'CR', 'TR', 'train_wall_s', 'run_folder']]"]

SPECS: dict[str, dict] = {
    "system": {
        "title": "System and software stack",
        "text": "Records the host, CPU, memory, accelerator and package versions every other "
                "artifact of this pipeline was made with (`system.json`).",
        "show": [
            "import pandas as pd\n"
            "pd.Series({k: v for k, v in result['packages'].items()}, name='version').to_frame()",
            "{k: result[k] for k in ('cpu_model', 'mem_total_gib', 'affinity_cpus', 'torch')}",
        ],
    },
    "baselines_classical": {
        "title": "Classical baselines: Social Force and ORCA",
        "text": "Evaluates the classical robot policies (SF, ORCA) in both settings (with and without "
                "human randomisation) on the `test` seed manifest with CrowdNav++'s test protocol, and "
                "writes the per-episode table (`episodes.csv`), the summary (`summary.csv`, "
                "`summary.md`), `metrics.json` and a few animations (`gifs/`). These are the SF and ORCA "
                "rows of the paper's main table; metric definitions are in `evonav/sim/metrics.py`.",
        "show": [
            "import pandas as pd\n"
            "from evonav.sim.metrics import format_summary\n\n"
            "summary = pd.read_csv(result['files']['summary'])\n"
            "format_summary(summary)",
            "episodes = pd.read_csv(result['files']['episodes'])\n"
            "episodes.groupby(['setting', 'policy'])['outcome'].value_counts().unstack(fill_value=0)",
            "from IPython.display import Image, display\n\n"
            "for path in result['gifs'][:1]:\n"
            "    print(path)\n"
            "    display(Image(filename=path))",
        ],
    },
    "collect": {
        "per_setting": True,
        "title": "Stage I dataset: pre-collected trajectories",
        "text": "Plays M scenarios with N_traj robot behaviours each (ORCA, SF, blind, noisy, slow, "
                "detours, stalls, wandering, retreats) in every setting, and stores them for "
                "Stage I scoring. The figure shows one scenario's trajectories by outcome.",
        "show": [
            "import pandas as pd\n"
            "pd.DataFrame({s: {k: v for k, v in d.items() if not isinstance(v, dict)} "
            "for s, d in result.items()})",
            "pd.DataFrame({s: d['outcomes'] for s, d in result.items()})",
            "from IPython.display import Image\n"
            "Image(filename=f\"{outdir}/scenario_{setting or params['settings'][0]}.png\")",
        ],
    },
    "stage1": {
        "per_setting": True,
        "title": "Stage I: evolution via analytical rules",
        "text": "Evolves reward candidates from the seed with the configured proposer; each "
                "candidate is scored by Score1, the mean per-frame Spearman correlation between "
                "the rules ranking (success > progress > collision) and its cumulative reward.",
        "show": [
            "result",
            "import json, pandas as pd\n"
            "pop = json.load(open(f'{outdir}/population.json'))\n"
            "pd.DataFrame(pop['ranking'])",
            "from IPython.display import Image\nImage(filename=f'{outdir}/convergence.png')",
            "print(pop['candidates'][0]['source'])",
        ],
    },
    "stage2": {
        "per_setting": True,
        "title": "Stage II: lightweight proxy rollouts",
        "text": "Each Stage I candidate trains a fresh lightweight A2C proxy for K2 steps per "
                "round; its metric tuple M(r) = (SR, NT, PL, ITR, SD) (+ CR, TR) on E2 short "
                "episodes goes back to the proposer, which edits the code. After G2 rounds the "
                "proposer ranks the candidates (R2).",
        "show": [
            "result",
            "import json, pandas as pd\n"
            "pd.DataFrame(json.load(open(f'{outdir}/population.json'))['ranking'])",
            "pd.read_csv(f'{outdir}/history.csv')",
            "from IPython.display import Image\nImage(filename=f'{outdir}/round_metrics.png')",
            "Image(filename=f'{outdir}/learning_curves.png')",
            "pd.read_csv(f'{outdir}/costs.csv').groupby('round')[['env_steps', 'wall_s', 'cpu_s']].sum()",
        ],
    },
    "stage3": {
        "per_setting": True,
        "title": "Stage III: final refinement",
        "text": "Full policies (CrowdNav++-class attention policy, PPO) are trained for K3 steps per "
                "candidate and round, evaluated on E3 full episodes at every human count, refined "
                "from their metrics, and ranked (R3), in one setting. The best reward is handed to the "
                "final evaluation as `best/reward.py` + `best/meta.json`. The numbers here "
                "(`best/evaluation.json`, `best_*`) are the **selection score** (stage3 manifest, the "
                "search's own training seeds), not the table's: those come from `final_evonav`. An "
                "untrained policy of the same architecture is the floor of the selection score.",
        "show": [
            "result",
            "import json, pandas as pd\n"
            "pd.DataFrame(json.load(open(f'{outdir}/population.json'))['ranking'])",
            "best = json.load(open(f'{outdir}/best/evaluation.json'))\npd.DataFrame(best['per_h'])",
            "print(f\"selection score: best SR {result['best_SR']:.3f} vs untrained SR {result['untrained_SR']:.3f}: \"\n"
            "      f\"{'beats' if result['best_beats_untrained_SR'] else 'does NOT beat'} the untrained policy\")",
            "from IPython.display import Image\nImage(filename=f'{outdir}/round_metrics.png')",
            "Image(filename=f'{outdir}/learning_curves.png')",
            "print(open(f'{outdir}/best/reward.py').read())",
        ],
    },
    "baselines_learned": {
        "title": "Learned baselines: CrowdNav++ and DS-RNN",
        "text": "The CrowdNav++ row (its built-in reward, the CrowdNav++-class attention policy) and the "
                "DS-RNN row (the structural-RNN policy with the reward and observation of CrowdNav++'s "
                "no-prediction env) through the final-evaluation protocol: fresh training seeds under "
                "the Stage III recipe, deterministic evaluation on the held-out `test` manifest at "
                "every H, in every setting. `tidy.csv` has one row per method x setting x H x seed "
                "with its run folder; `summary.csv` the mean, std and 95 % interval over seeds.",
        "show": FINAL_SHOW,
    },
    "final_evonav": {
        "per_setting": True,
        "title": "EvoNav row: Stage III's winner, retrained and evaluated on held-out scenarios",
        "text": "Stage III's winner of this setting (`out/stage3/<setting>/best/reward.py`) is trained "
                "from scratch with fresh seeds under the Stage III recipe and evaluated on the "
                "held-out `test` manifest, exactly like every other learned row.",
        "show": FINAL_SHOW + ["print(open(f\"out/stage3/{setting or params['settings'][0]}/best/reward.py\").read())"],
    },
    "final_eureka": {
        "per_setting": True,
        "title": "Eureka row: the Eureka search's winner, retrained and evaluated on held-out scenarios",
        "text": "The Eureka stage's winner of this setting (`out/eureka/<setting>/best/reward.py`) through "
                "the same final-evaluation protocol as every learned row.",
        "show": FINAL_SHOW,
    },
    "final_card": {
        "per_setting": True,
        "title": "CARD row: the CARD search's winner, retrained and evaluated on held-out scenarios",
        "text": "The CARD stage's winner of this setting (`out/card/<setting>/best/reward.py`) through "
                "the same final-evaluation protocol as every learned row.",
        "show": FINAL_SHOW,
    },
    "table_main": {
        "title": "Main table (paper Table 1): ours beside the paper's",
        "text": "Every method (SF, ORCA, DS-RNN, CrowdNav++, Eureka, CARD, EvoNav) in both settings, "
                "SR CR TR NT PL ITR SD, our held-out numbers (mean ± std over training seeds) with the "
                "paper's in brackets. Methods whose stage has not run show as missing. "
                "`main_table.csv` names the tidy file and run keys behind every cell.",
        "show": [
            "result['table']",
            "from IPython.display import Image\nImage(filename=result['files']['figure'])",
            "import pandas as pd\npd.read_csv(result['files']['csv']).query(\"status == 'ok'\")[['setting', 'method', 'metric', 'ours', 'ours_std', 'paper', 'source']]",
        ],
    },
    "eureka": {
        "title": "Baseline: Eureka",
        "per_setting": True,
        "text": "Eureka on the same simulator, sandbox, LLM layer and training recipe: I iterations of K "
                "reward samples, each trained in full with Stage III's recipe; the iteration's best "
                "(highest training-time success) and its reward reflection (component statistics "
                "every tenth of training) seed the next iteration. The winner goes to the final "
                "evaluation protocol as `best/reward.py`.",
        "show": [
            "result",
            "import pandas as pd\npd.read_csv(f'{outdir}/history.csv')",
            "pd.read_csv(f'{outdir}/costs.csv').groupby('round')[['env_steps', 'wall_s', 'cpu_s']].sum()",
            "from IPython.display import Image\nImage(filename=f'{outdir}/progress.png')",
        ],
    },
    "card": {
        "title": "Baseline: CARD",
        "per_setting": True,
        "text": "CARD on the same simulator, sandbox, LLM layer and training recipe: one Coder sample "
                "per iteration with a cumulative history; from the second iteration on, Trajectory "
                "Preference Evaluation on the bank of trained policies' rollouts decides between "
                "training (process and trajectory feedback) and preference feedback. The winner goes "
                "to the final evaluation protocol as `best/reward.py`.",
        "show": [
            "result",
            "import pandas as pd\npd.read_csv(f'{outdir}/history.csv')",
            "pd.read_csv(f'{outdir}/costs.csv')",
            "from IPython.display import Image\nImage(filename=f'{outdir}/progress.png')",
        ],
    },
    "ablation": {
        "title": "Stage ablation (paper Table 2): CrowdNav++ and the best reward after each stage",
        "per_setting": True,
        "text": "R1[0] (Stage I), R2[0] (Stage I+II), R3[0] (Full) and CrowdNav++'s reward, each "
                "retrained with fresh seeds and evaluated on the held-out `test` manifest by the "
                "final-evaluation protocol (the CrowdNav++ and Full runs are shared with "
                "`baselines_learned` / `final_evonav` through the run cache). SR CR TR mean ± std over "
                "training seeds, the paper's Table 2 in brackets; `ablation.csv` names the run keys "
                "behind every cell.",
        "show": [
            "result['table']",
            "from IPython.display import Image\nImage(filename=result['files']['figure'])",
            "import pandas as pd\npd.read_csv(result['files']['csv'])[['row', 'metric', 'ours', 'ours_std', 'n_seeds', 'paper', 'status', 'run_keys']]",
            "result['rewards']",
        ],
    },
    "proxy_consistency": {
        "title": "Proxy consistency: do cheap fidelities rank reward code like expensive ones?",
        "per_setting": True,
        "text": "The Stage I finalists (top of R1) are trained and evaluated unrefined at Stage II "
                "fidelity and at Stage III fidelity (each stage's recipe and selection manifest); "
                "Spearman rho12 (Score1 vs Stage II q = SR - CR) and rho23 (Stage II vs Stage III q) "
                "with bootstrap 95 % intervals, top-k preservation, and the score distributions per "
                "stage. The same statistics for the lineages as the refinement carried them are "
                "labelled 'as refined'. The paper expects rho12, rho23 > 0.5 (appendix).",
        "show": [
            "result['table']",
            "from IPython.display import Image\nImage(filename=result['files']['figure'])",
            "import pandas as pd\npd.read_csv(result['files']['csv'])",
            "pd.read_csv(result['files']['measurements'])[['fidelity', 'candidate', 'score1', 'SR', 'CR', 'q', 'q_std', 'q_seeds', 'manifest', 'ok']]",
        ],
    },
    "behaviour": {
        "title": "Behaviour: trained and classical policies on the same held-out scenarios",
        "text": "CrowdNav++'s and EvoNav's trained policies (the final evaluation's run folders, "
                "training seed `behaviour.train_seed`) and ORCA / SF on the same `test` scenarios at "
                "H = `behaviour.human_num`. Scenarios are chosen by rule, not by hand: the first k "
                "scanned scenarios (manifest order) where the CrowdNav++ and EvoNav outcomes differ, "
                "then r drawn with a seeded RNG from the rest (docs/fidelity.md). `behaviour.csv` has "
                "each policy's outcome, time, path length and min distance on each, with why it was "
                "chosen; a policy whose run is missing is listed with the reason.",
        "show": [
            "result['table']",
            "from IPython.display import Image, display\nImage(filename=result['files']['figure'])",
            "{k: v for k, v in result['metrics'].items()}",
            "for g in result['gifs'][:4]:\n    print(g)\n    display(Image(filename=g))",
        ],
    },
    "overview": {
        "title": "Overview: every table and figure of this run",
        "text": "The last stage. It gathers what every other stage wrote under `out/` (nothing is "
                "recomputed): the run's preset, settings and H, the system, the classical "
                "baselines, Stage I / II / III, the reward-design baselines, the final evaluation, "
                "the main table (ours beside the paper's) and the analyses (ablation, proxy "
                "consistency, LLM comparison, cost, behaviour). A stage that has not run shows as "
                "missing. `overview.md` is the same as one Markdown file.",
        "show": [
            "from IPython.display import Image, Markdown, display\n\n"
            "f = result['facts']\n"
            "display(Markdown(f\"**preset {f['preset']}**, settings {', '.join(f['settings'])}, \"\n"
            "                 f\"H = {f['H']}; {f['stages_run']} stages ran\"))\n"
            "display(Image(filename=result['files']['figure']))",
            "for sec in result['sections']:\n"
            "    display(Markdown(f\"## {sec['title']}\\n\\n{sec['text']}\"))\n"
            "    for fig in sec['figures']:\n"
            "        display(Image(filename=fig, width=720))",
        ],
    },
    "card_trainall": {
        "title": "CARD, training every sample (skip_training_on_tpe_fail: false)",
        "per_setting": True,
        "text": "The CARD stage once more with one override: a reward that fails Trajectory Preference "
                "Evaluation is trained anyway (the released code's behaviour; the `card` stage follows "
                "the paper's reading and skips it). It exists so the cost table shows CARD in both skip "
                "settings from a real run; its winner does not feed the main table.",
        "show": [
            "result",
            "import pandas as pd\npd.read_csv(f'{outdir}/history.csv')",
            "pd.read_csv(f'{outdir}/costs.csv')",
        ],
    },
    "llm_comparison": {
        "title": "LLM comparison (paper appendix, tab:llm_comparison)",
        "text": "The EvoNav search once per proposer configuration of `llm_comparison.runs` (Stage I, "
                "or Stages I..III per `llm_comparison.stages`), each with its own recorded transcript in "
                "`runs/<label>/stage<k>/llm`; each winner is retrained with fresh seeds and evaluated on "
                "the held-out test manifest by the final-evaluation protocol, beside CrowdNav++. A "
                "configuration whose server does not answer is reported *not run* with the reason; one "
                "with a `transcript` replays it without a server. SR in percent at the main table's H; "
                "tokens and cost from the usage ledgers.",
        "show": [
            "result['table']",
            "from IPython.display import Image\nImage(filename=result['files']['figure'])",
            "import pandas as pd\npd.read_csv(result['files']['csv'])[['label', 'status', 'reason', 'SR', 'SR_std', 'n_seeds', 'tokens', 'tokens_kind', 'cost_usd', 'winner', 'sr_source']]",
        ],
    },
    "cost": {
        "title": "Cost per method (paper appendix, tab:cost_simple)",
        "text": "Trainings, env-steps, CPU-hours, GPU-hours, LLM calls and tokens of every method "
                "(EvoNav by stage and its final evaluation, Eureka, CARD in both skip settings, "
                "CrowdNav++), read from the recorded accounting (`costs.csv`, `tidy.csv`, `run.json`, "
                "the usage ledgers), priced at `cost.prices` (GPU and token prices derived from the "
                "paper's table), and the savings EvoNav vs CARD. On a CPU-only run GPU-hours are 0: the "
                "CPU-priced total then carries the comparison. `cost.csv` names the file behind every number.",
        "show": [
            "result['table']",
            "result['savings']",
            "from IPython.display import Image\nImage(filename=result['files']['figure'])",
        ],
    },
    "replication": {
        "per_method": True,
        "title": "Search-level replication of one reward-design method",
        "text": "The method's whole search (EvoNav: Stages I-III; Eureka; CARD) again with each search "
                "seed of `replication.search_seeds`, in `replication.setting`; each winner retrained once "
                "(one fresh training seed) and evaluated on the held-out test manifest by the final "
                "protocol. `replication.csv` has one row per search seed: status, winner, what the "
                "search spent, and the final metrics at the table's H.",
        "show": [
            "import pandas as pd\nrows = pd.read_csv(result['table'])\n"
            "rows[[c for c in ('search_seed', 'status', 'reason', 'winner_id', 'search_env_steps', "
            "'search_train_cpu_s', 'train_seed', 'SR', 'CR', 'TR') if c in rows]]",
            "result['metrics']",
        ],
    },
    "replication_table": {
        "title": "Search-level replication: spread over search seeds beside spread over training seeds",
        "text": "For each reward-design method, SR / CR / TR over the replicated searches (one training "
                "seed each) beside the main table's one search over its fresh training seeds, same "
                "setting, H and held-out protocol. A spread of one value is written n/a.",
        "show": [
            "from IPython.display import Markdown\nMarkdown(open(result['files']['md']).read())",
            "from IPython.display import Image\nImage(filename=result['files']['figure'])",
        ],
    },
}


def build(name: str, spec: dict) -> nbformat.NotebookNode:
    nb = new_notebook()
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nb.metadata["language_info"] = {"name": "python"}
    cells = [
        new_markdown_cell(f"# {spec['title']}\n\n{spec['text']}\n\n"
                          f"Run by DVC through papermill (stage `{name}`), or by hand in JupyterLab. "
                          f"The same work runs without Jupyter as `evonav stage {name}`."),
        new_code_cell(f'params_path = "params.yaml"\noutdir = "out/{name}"'
                      + ("\nsetting = None  # random | no_random (None: the first of params 'settings')"
                         if spec.get("per_setting") else "")
                      + ("\nmethod = None  # evonav | eureka | card (None: the first of params "
                         "replication.methods)" if spec.get("per_method") else "")),
        new_code_cell(
            "from evonav.params import load_params\n"
            f"from evonav.stages import {name} as stage\n\n"
            "params = load_params(params_path)\n"
            + ("result = stage.run(params, outdir, setting=setting)" if spec.get("per_setting")
               else "result = stage.run(params, outdir, method=method)" if spec.get("per_method")
               else "result = stage.run(params, outdir)")
        ),
    ]
    cells[1].metadata["tags"] = ["parameters"]
    cells += [new_code_cell(src) for src in spec.get("show", [])]
    for i, cell in enumerate(cells):  # stable ids: regenerating an unchanged spec changes no byte
        cell.id = f"{name}-{i}"
    nb.cells = cells
    return nb


def main() -> None:
    for name, spec in SPECS.items():
        path = ROOT / "notebooks" / f"{name}.ipynb"
        nbformat.write(build(name, spec), path)
        print(f"wrote {path.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
