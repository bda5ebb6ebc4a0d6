# Each stage runs its notebook through papermill; the notebook calls evonav.stages.<name>.run.
# DVC deletes a stage's outs before running it, and papermill does not create folders: hence mkdir -p.
# Every value a stage reads is listed under its params (whole groups where it reads the group).
stages:
  system:
    cmd: mkdir -p out/system && papermill --engine evonav --log-level WARNING notebooks/system.ipynb out/system/system.ipynb
      -p params_path params.yaml -p outdir out/system
    deps:
      - notebooks/system.ipynb
      - evonav/stages/system.py
      - evonav/runrecord.py
    params:
      - preset
    outs:
      - out/system

  baselines_classical:
    cmd: mkdir -p out/baselines_classical && papermill --engine evonav --log-level WARNING notebooks/baselines_classical.ipynb
      out/baselines_classical/baselines_classical.ipynb -p params_path params.yaml -p outdir out/baselines_classical
      && cp out/baselines_classical/metrics.json out/baselines_classical_metrics.json
    deps:
      - notebooks/baselines_classical.ipynb
      - evonav/stages/baselines_classical.py
      - evonav/sim
    params:
      - preset
      - sim
      - eval
      - baselines_classical
    outs:
      - out/baselines_classical
    metrics:
      - out/baselines_classical_metrics.json:
          cache: false

  collect:
    foreach: ${settings}
    do:
      cmd: mkdir -p data/trajectories/${item} && papermill --engine evonav --log-level WARNING notebooks/collect.ipynb
        data/trajectories/${item}/collect.ipynb -p params_path params.yaml -p outdir data/trajectories/${item}
        -p setting ${item}
      deps:
        - notebooks/collect.ipynb
        - evonav/stages/collect.py
        - evonav/data
        - evonav/sim
      params:
        - preset
        - sim
        - collect
      outs:
        - data/trajectories/${item}

  stage1:
    foreach: ${settings}
    do:
      cmd: mkdir -p out/stage1/${item} && papermill --engine evonav --log-level WARNING notebooks/stage1.ipynb
        out/stage1/${item}/stage1.ipynb -p params_path params.yaml -p outdir out/stage1/${item}
        -p setting ${item} && cp out/stage1/${item}/metrics.json out/stage1_${item}_metrics.json
      deps:
        - notebooks/stage1.ipynb
        - evonav/stages/stage1.py
        - evonav/search
        - evonav/stages/_reach.py
        - evonav/rewards
        - evonav/llm
        - evonav/prompts
        - data/trajectories/${item}
      params:
        - preset
        - seed
        - stage1
        - llm
      outs:
        - out/stage1/${item}:
            persist: true
      metrics:
        - out/stage1_${item}_metrics.json:
            cache: false

  stage2:
    foreach: ${settings}
    do:
      cmd: mkdir -p out/stage2/${item} && papermill --engine evonav --log-level WARNING notebooks/stage2.ipynb
        out/stage2/${item}/stage2.ipynb -p params_path params.yaml -p outdir out/stage2/${item}
        -p setting ${item} && cp out/stage2/${item}/metrics.json out/stage2_${item}_metrics.json
      deps:
        - notebooks/stage2.ipynb
        - evonav/stages/stage2.py
        - evonav/stages/_refine.py
        - evonav/stages/_reach.py
        - evonav/search
        - evonav/rl
        - evonav/sim
        - evonav/rewards
        - evonav/llm
        - out/stage1/${item}/population.json
      params:
        - preset
        - seed
        - sim
        - eval
        - stage2
        - search
        - stage1.population
        - stage3.population
        - stage3.rounds
        - stage3.train_steps
        - stage3.train_seeds
        - llm
      outs:
        - out/stage2/${item}:
            persist: true
      metrics:
        - out/stage2_${item}_metrics.json:
            cache: false

  stage3:
    foreach: ${settings}
    do:
      cmd: mkdir -p out/stage3/${item} && papermill --engine evonav --log-level WARNING notebooks/stage3.ipynb
        out/stage3/${item}/stage3.ipynb -p params_path params.yaml -p outdir out/stage3/${item}
        -p setting ${item} && cp out/stage3/${item}/metrics.json out/stage3_${item}_metrics.json
      deps:
        - notebooks/stage3.ipynb
        - evonav/stages/stage3.py
        - evonav/stages/_refine.py
        - evonav/stages/_reach.py
        - evonav/search
        - evonav/rl
        - evonav/sim
        - evonav/rewards
        - evonav/llm
        - out/stage2/${item}/population.json
      params:
        - preset
        - seed
        - sim
        - eval
        - stage3
        - search
        - stage1.population
        - stage2.population
        - stage2.rounds
        - stage2.train_steps
        - stage2.train_seeds
        - stage2.algo
        - llm
      outs:
        - out/stage3/${item}:
            persist: true
      metrics:
        - out/stage3_${item}_metrics.json:
            cache: false

  # Final evaluation (evonav.rl.protocol): fresh training seeds under the Stage III recipe,
  # held-out test manifest. Trainings are cached in final_eval.cache_dir (outside the outs), so
  # a killed or re-run stage reuses finished runs.
  baselines_learned:
    cmd: mkdir -p out/baselines_learned && papermill --engine evonav --log-level WARNING notebooks/baselines_learned.ipynb
      out/baselines_learned/baselines_learned.ipynb -p params_path params.yaml -p outdir out/baselines_learned
      && cp out/baselines_learned/metrics.json out/baselines_learned_metrics.json
    deps:
      - notebooks/baselines_learned.ipynb
      - evonav/stages/baselines_learned.py
      - evonav/stages/_final.py
      - evonav/rl
      - evonav/sim
      - evonav/rewards
    params:
      - preset
      - settings
      - sim
      - eval
      - final_eval
      - stage3.train_steps
      - stage3.algo
      - stage3.policy
      - stage3.human_num
      - stage3.crowd
      - stage3.human_nums
      - stage3.timeout_s
    outs:
      - out/baselines_learned
    metrics:
      - out/baselines_learned_metrics.json:
          cache: false

  final_evonav:
    foreach: ${settings}
    do:
      cmd: mkdir -p out/final_evonav/${item} && papermill --engine evonav --log-level WARNING notebooks/final_evonav.ipynb
        out/final_evonav/${item}/final_evonav.ipynb -p params_path params.yaml -p outdir out/final_evonav/${item}
        -p setting ${item} && cp out/final_evonav/${item}/metrics.json out/final_evonav_${item}_metrics.json
      deps:
        - notebooks/final_evonav.ipynb
        - evonav/stages/final_evonav.py
        - evonav/stages/_final.py
        - evonav/rl
        - evonav/sim
        - evonav/rewards
        - out/stage3/${item}/best/reward.py
      params:
        - preset
        - sim
        - eval
        - final_eval
        - stage3.train_steps
        - stage3.algo
        - stage3.policy
        - stage3.human_num
        - stage3.crowd
        - stage3.human_nums
        - stage3.timeout_s
      outs:
        - out/final_evonav/${item}
      metrics:
        - out/final_evonav_${item}_metrics.json:
            cache: false

  # Reward-design baselines (issue 13): one run per simulator setting; outs out/<stage>/<setting>/.
  # The winner (best/reward.py + best/meta.json) is retrained and evaluated by the final protocol.
  eureka:
    foreach: ${settings}
    do:
      cmd: mkdir -p out/eureka/${item} && papermill --engine evonav --log-level WARNING notebooks/eureka.ipynb
        out/eureka/${item}/eureka.ipynb -p params_path params.yaml -p outdir out/eureka/${item}
        -p setting ${item} && cp out/eureka/${item}/metrics.json out/eureka_${item}_metrics.json
      deps:
        - notebooks/eureka.ipynb
        - evonav/stages/eureka.py
        - evonav/stages/_baseline.py
        - evonav/stages/_reach.py
        - evonav/search
        - evonav/rl
        - evonav/sim
        - evonav/rewards
        - evonav/llm
      params:
        - preset
        - seed
        - sim
        - eval
        - stage3
        - eureka
        - search
        - stage1.population
        - stage2.population
        - stage2.rounds
        - stage2.train_steps
        - stage2.train_seeds
        - stage2.algo
        - llm
      outs:
        - out/eureka/${item}:
            persist: true
      metrics:
        - out/eureka_${item}_metrics.json:
            cache: false

  card:
    foreach: ${settings}
    do:
      cmd: mkdir -p out/card/${item} && papermill --engine evonav --log-level WARNING notebooks/card.ipynb
        out/card/${item}/card.ipynb -p params_path params.yaml -p outdir out/card/${item}
        -p setting ${item} && cp out/card/${item}/metrics.json out/card_${item}_metrics.json
      deps:
        - notebooks/card.ipynb
        - evonav/stages/card.py
        - evonav/stages/_baseline.py
        - evonav/stages/_reach.py
        - evonav/search
        - evonav/rl
        - evonav/sim
        - evonav/rewards
        - evonav/llm
      params:
        - preset
        - seed
        - sim
        - eval
        - stage3
        - card
        - search
        - stage1.population
        - stage2.population
        - stage2.rounds
        - stage2.train_steps
        - stage2.train_seeds
        - stage2.algo
        - llm
      outs:
        - out/card/${item}:
            persist: true
      metrics:
        - out/card_${item}_metrics.json:
            cache: false

  final_eureka:
    foreach: ${settings}
    do:
      cmd: mkdir -p out/final_eureka/${item} && papermill --engine evonav --log-level WARNING notebooks/final_eureka.ipynb
        out/final_eureka/${item}/final_eureka.ipynb -p params_path params.yaml -p outdir out/final_eureka/${item}
        -p setting ${item} && cp out/final_eureka/${item}/metrics.json out/final_eureka_${item}_metrics.json
      deps:
        - notebooks/final_eureka.ipynb
        - evonav/stages/final_eureka.py
        - evonav/stages/_final.py
        - evonav/rl
        - evonav/sim
        - evonav/rewards
        - out/eureka/${item}/best
      params:
        - preset
        - sim
        - eval
        - final_eval
        - stage3.train_steps
        - stage3.algo
        - stage3.policy
        - stage3.human_num
        - stage3.crowd
        - stage3.human_nums
        - stage3.timeout_s
      outs:
        - out/final_eureka/${item}
      metrics:
        - out/final_eureka_${item}_metrics.json:
            cache: false

  final_card:
    foreach: ${settings}
    do:
      cmd: mkdir -p out/final_card/${item} && papermill --engine evonav --log-level WARNING notebooks/final_card.ipynb
        out/final_card/${item}/final_card.ipynb -p params_path params.yaml -p outdir out/final_card/${item}
        -p setting ${item} && cp out/final_card/${item}/metrics.json out/final_card_${item}_metrics.json
      deps:
        - notebooks/final_card.ipynb
        - evonav/stages/final_card.py
        - evonav/stages/_final.py
        - evonav/rl
        - evonav/sim
        - evonav/rewards
        - out/card/${item}/best
      params:
        - preset
        - sim
        - eval
        - final_eval
        - stage3.train_steps
        - stage3.algo
        - stage3.policy
        - stage3.human_num
        - stage3.crowd
        - stage3.human_nums
        - stage3.timeout_s
      outs:
        - out/final_card/${item}
      metrics:
        - out/final_card_${item}_metrics.json:
            cache: false

  # The paper's Table 1 beside ours. It reads every final-evaluation stage's tidy.csv under
  # out/ (a stage for another method adds its folder to the deps below).
  table_main:
    cmd: mkdir -p out/table_main && papermill --engine evonav --log-level WARNING notebooks/table_main.ipynb
      out/table_main/table_main.ipynb -p params_path params.yaml -p outdir out/table_main
      && cp out/table_main/metrics.json out/table_main_metrics.json
    deps:
      - notebooks/table_main.ipynb
      - evonav/stages/table_main.py
      - evonav/report/table_main.py
      - evonav/report/budget_labels.py
      - evonav/report/paper_table1.csv
      - out/baselines_classical/summary.csv
      - out/baselines_learned/tidy.csv
      - out/final_evonav
      - out/final_eureka
      - out/final_card
    params:
      - preset
      - table_main
      - final_eval
      - stage3.train_steps
    outs:
      - out/table_main
    metrics:
      - out/table_main_metrics.json:
          cache: false

  # The paper's Table 2 (issue 15): the best reward after each stage (R1[0], R2[0], R3[0]) and
  # CrowdNav++'s, retrained and evaluated by the final-evaluation protocol; CrowdNav++ and
  # EvoNav (Full) share final_eval's run cache with baselines_learned / final_evonav.
  ablation:
    foreach: ${settings}
    do:
      cmd: mkdir -p out/ablation/${item} && papermill --engine evonav --log-level WARNING notebooks/ablation.ipynb
        out/ablation/${item}/ablation.ipynb -p params_path params.yaml -p outdir out/ablation/${item}
        -p setting ${item} && cp out/ablation/${item}/metrics.json out/ablation_${item}_metrics.json
      deps:
        - notebooks/ablation.ipynb
        - evonav/stages/ablation.py
        - evonav/stages/_common.py
        - evonav/report/ablation.py
        - evonav/report/budget_labels.py
        - evonav/report/paper_ablation.csv
        - evonav/rl
        - evonav/sim
        - evonav/rewards
        - out/stage1/${item}/population.json
        - out/stage2/${item}/population.json
        - out/stage3/${item}/best/reward.py
      params:
        - preset
        - sim
        - eval
        - final_eval
        - stage2.input
        - stage3.input
        - stage3.train_steps
        - stage3.algo
        - stage3.policy
        - stage3.human_num
        - stage3.crowd
        - stage3.human_nums
        - stage3.timeout_s
        - ablation
      outs:
        - out/ablation/${item}
      metrics:
        - out/ablation_${item}_metrics.json:
            cache: false

  # The proxy-consistency hypothesis (issue 15): Stage I finalists re-measured unrefined at Stage
  # II and III fidelity (trainings cached in proxy_consistency.cache_dir), plus the lineages as
  # the refinement carried them.
  proxy_consistency:
    foreach: ${settings}
    do:
      cmd: mkdir -p out/proxy_consistency/${item} && papermill --engine evonav --log-level WARNING notebooks/proxy_consistency.ipynb
        out/proxy_consistency/${item}/proxy_consistency.ipynb -p params_path params.yaml -p outdir out/proxy_consistency/${item}
        -p setting ${item} && cp out/proxy_consistency/${item}/metrics.json out/proxy_consistency_${item}_metrics.json
      deps:
        - notebooks/proxy_consistency.ipynb
        - evonav/stages/proxy_consistency.py
        - evonav/stages/_common.py
        - evonav/report/proxy.py
        - evonav/search
        - evonav/rl
        - evonav/sim
        - evonav/rewards
        - out/stage1/${item}/population.json
        - out/stage2/${item}/history.csv
        - out/stage2/${item}/population.json
        - out/stage3/${item}/history.csv
        - evonav/data
        - data/trajectories/${item}
        - benchmarks/results/fidelity_sweep/outcomes
      params:
        - preset
        - seed
        - sim
        - eval
        - sandbox
        - stage1.dataset
        - stage1.scenarios
        - stage1.workers
        - stage1.budget_s
        - stage1.rules
        - stage2.input
        - stage2.algo
        - stage2.policy
        - stage2.human_num
        - stage2.crowd
        - stage2.horizon_steps
        - stage2.outcome_horizon
        - stage2.timeout_s
        - stage3.algo
        - stage3.policy
        - stage3.human_num
        - stage3.crowd
        - stage3.timeout_s
        - proxy_consistency
      outs:
        - out/proxy_consistency/${item}
      metrics:
        - out/proxy_consistency_${item}_metrics.json:
            cache: false
  # Issue 15 (b15): trained and classical policies on the same held-out scenarios, chosen by rule.
  behaviour:
    cmd: mkdir -p out/behaviour && papermill --engine evonav --log-level WARNING notebooks/behaviour.ipynb
      out/behaviour/behaviour.ipynb -p params_path params.yaml -p outdir out/behaviour
      && cp out/behaviour/metrics.json out/behaviour_metrics.json
    deps:
      - notebooks/behaviour.ipynb
      - evonav/stages/behaviour.py
      - evonav/report/behaviour.py
      - evonav/sim
      - evonav/rl
      - out/baselines_learned
      - out/final_evonav
    params:
      - preset
      - settings
      - sim
      - eval
      - table_main.human_num
      - final_eval.train_seeds
      - final_eval.episodes
      - behaviour
    outs:
      - out/behaviour
    metrics:
      - out/behaviour_metrics.json:
          cache: false

  # The last stage: gathers every other stage's outs (nothing recomputed). A new analysis stage
  # adds its out folder here (and its name to params overview.analyses).
  overview:
    cmd: mkdir -p out/overview && papermill --engine evonav --log-level WARNING notebooks/overview.ipynb
      out/overview/overview.ipynb -p params_path params.yaml -p outdir out/overview
      && cp out/overview/metrics.json out/overview_metrics.json
    deps:
      - notebooks/overview.ipynb
      - evonav/stages/overview.py
      - evonav/report/overview.py
      - evonav/report/overview_figure.py
      - out/system
      - out/baselines_classical
      - data/trajectories
      - out/stage1
      - out/stage2
      - out/stage3
      - out/eureka
      - out/card
      - out/baselines_learned
      - out/final_evonav
      - out/final_eureka
      - out/final_card
      - out/table_main
      - out/behaviour
      - out/ablation
      - out/proxy_consistency
      - out/llm_comparison
      - out/replication_table
      - out/cost
      - out/card_trainall
    params:
      - preset
      - settings
      - table_main.human_num
      - overview
    outs:
      - out/overview
    metrics:
      - out/overview_metrics.json:
          cache: false

  # Issue 15 (l15): CARD once more with card.skip_training_on_tpe_fail: false (the released code
  # trains a reward that fails TPE anyway), so the cost table shows CARD in both skip settings
  # from a real run. Its winner does not feed the main table.
  card_trainall:
    foreach: ${settings}
    do:
      cmd: mkdir -p out/card_trainall/${item} && papermill --engine evonav --log-level WARNING notebooks/card_trainall.ipynb
        out/card_trainall/${item}/card_trainall.ipynb -p params_path params.yaml -p outdir out/card_trainall/${item}
        -p setting ${item} && cp out/card_trainall/${item}/metrics.json out/card_trainall_${item}_metrics.json
      deps:
        - notebooks/card_trainall.ipynb
        - evonav/stages/card_trainall.py
        - evonav/stages/card.py
        - evonav/stages/_baseline.py
        - evonav/stages/_reach.py
        - evonav/search
        - evonav/rl
        - evonav/sim
        - evonav/rewards
        - evonav/llm
      params:
        - preset
        - seed
        - sim
        - eval
        - stage3
        - card
        - search
        - stage1.population
        - stage2.population
        - stage2.rounds
        - stage2.train_steps
        - stage2.train_seeds
        - stage2.algo
        - llm
      outs:
        - out/card_trainall/${item}:
            persist: true
      metrics:
        - out/card_trainall_${item}_metrics.json:
            cache: false

  # The paper's LLM comparison: the EvoNav search once per llm_comparison.runs entry (its own
  # transcripts under out/llm_comparison/runs/<label>/), each winner through the final protocol
  # (shared cache), plus CrowdNav++ (a cache hit after baselines_learned). Persistent: the
  # searches resume and keep their recordings.
  llm_comparison:
    cmd: mkdir -p out/llm_comparison && papermill --engine evonav --log-level WARNING notebooks/llm_comparison.ipynb
      out/llm_comparison/llm_comparison.ipynb -p params_path params.yaml -p outdir out/llm_comparison
      && cp out/llm_comparison/metrics.json out/llm_comparison_metrics.json
    deps:
      - notebooks/llm_comparison.ipynb
      - evonav/stages/llm_comparison.py
      - evonav/report/llm_comparison.py
      - evonav/stages/_reach.py
      - evonav/report/paper_llm_comparison.csv
      - evonav/stages/stage1.py
      - evonav/stages/stage2.py
      - evonav/stages/stage3.py
      - evonav/stages/_refine.py
      - evonav/search
      - evonav/rl
      - evonav/sim
      - evonav/rewards
      - evonav/llm
      - evonav/prompts
      - data/trajectories
      - out/baselines_learned/tidy.csv
    params:
      - preset
      - seed
      - settings
      - sandbox
      - sim
      - eval
      - stage1
      - stage2
      - stage3
      - llm
      - final_eval
      - table_main.human_num
      - llm_comparison
    outs:
      - out/llm_comparison:
          persist: true
    metrics:
      - out/llm_comparison_metrics.json:
          cache: false

  # Search-level replication (issue 26): one entry per reward-design method (each runs alone); every
  # replicated search folder is persistent, the final trainings share final_eval's run cache.
  replication:
    foreach: ${replication.methods}
    do:
      cmd: mkdir -p out/replication/${item} && papermill --engine evonav --log-level WARNING notebooks/replication.ipynb
        out/replication/${item}/replication.ipynb -p params_path params.yaml -p outdir out/replication/${item}
        -p method ${item} && cp out/replication/${item}/metrics.json out/replication_${item}_metrics.json
      deps:
        - notebooks/replication.ipynb
        - evonav/stages/replication.py
        - evonav/stages/stage1.py
        - evonav/stages/stage2.py
        - evonav/stages/stage3.py
        - evonav/stages/_refine.py
        - evonav/stages/eureka.py
        - evonav/stages/card.py
        - evonav/stages/_baseline.py
        - evonav/stages/_reach.py
        - evonav/search
        - evonav/rl
        - evonav/sim
        - evonav/rewards
        - evonav/llm
        - evonav/prompts
        - data/trajectories
      params:
        - preset
        - seed
        - settings
        - sandbox
        - sim
        - eval
        - search
        - stage1
        - stage2
        - stage3
        - eureka
        - card
        - llm
        - final_eval
        - table_main.human_num
        - replication
      outs:
        - out/replication/${item}:
            persist: true
      metrics:
        - out/replication_${item}_metrics.json:
            cache: false

  replication_table:
    cmd: mkdir -p out/replication_table && papermill --engine evonav --log-level WARNING notebooks/replication_table.ipynb
      out/replication_table/replication_table.ipynb -p params_path params.yaml -p outdir out/replication_table
      && cp out/replication_table/metrics.json out/replication_table_metrics.json
    deps:
      - notebooks/replication_table.ipynb
      - evonav/stages/replication_table.py
      - evonav/report/replication.py
      - out/replication
      - out/final_evonav
      - out/final_eureka
      - out/final_card
    params:
      - preset
      - settings
      - final_eval
      - table_main.human_num
      - replication
    outs:
      - out/replication_table
    metrics:
      - out/replication_table_metrics.json:
          cache: false

  # The paper's cost table from the recorded accounting of every search and final stage.
  cost:
    cmd: mkdir -p out/cost && papermill --engine evonav --log-level WARNING notebooks/cost.ipynb
      out/cost/cost.ipynb -p params_path params.yaml -p outdir out/cost
      && cp out/cost/metrics.json out/cost_metrics.json
    deps:
      - notebooks/cost.ipynb
      - evonav/stages/cost.py
      - evonav/report/cost.py
      - evonav/report/cost_budget.py
      - evonav/report/cost_render.py
      - evonav/search/budget.py
      - evonav/report/paper_cost.csv
      - out/stage1
      - out/stage2
      - out/stage3
      - out/final_evonav
      - out/eureka
      - out/final_eureka
      - out/card
      - out/final_card
      - out/card_trainall
      - out/baselines_learned/tidy.csv
    params:
      - preset
      - settings
      - cost
      - search
      - stage1
      - stage2
      - stage3
      - eureka
      - card
    outs:
      - out/cost
    metrics:
      - out/cost_metrics.json:
          cache: false
