preset: laptop
seed: 0
settings:
- random
sim:
  human_num: 20
  max_human_num: 20
eval:
  episodes: 100
  human_num: 20
baselines_classical:
  settings:
  - random
  - no_random
  policies:
  - orca
  - orca_frozen
  - social_force
  gifs: 2
collect:
  scenarios: 100
  trajectories: 10
  batch_size: 32
sandbox:
  require: auto
  uid_base: 300000
stage1:
  dataset: data/trajectories/{setting}
  scenarios: null
  population: 8
  generations: 10
  elites: 1
  mutation: 0.5
  crossover: 0.25
  restart: 0.25
  max_repairs: 2
  on_few_valid: fail
  workers: 2
  budget_s: 120
  rules:
    key:
    - succeeded
    - not_collided
    - progress
    progress_bin: 0.0
    constant_reward_score: 0.0
stage2:
  input: out/stage1/{setting}/population.json
  population: 8
  rounds: 4
  train_steps: 40000
  algo: a2c_proxy
  policy: proxy_a2c
  human_num: 5
  train_seeds:
  - 0
  eval_episodes: 50
  horizon_steps: 100
  workers: 2
  backend: process
  ray_address: null
  device: cpu
  timeout_s: 900
  revert_z: 1.0
stage3:
  input: out/stage2/{setting}/population.json
  population: 2
  rounds: 2
  train_steps: 800000
  algo: ppo_laptop
  policy: crowdnav_laptop
  human_num: 5
  train_seeds:
  - 0
  eval_episodes: 100
  human_nums:
  - 5
  - 10
  - 15
  - 20
  workers: 2
  backend: process
  ray_address: null
  device: cpu
  timeout_s: 1800
  revert_z: 1.0
final_eval:
  recipe: stage3
  train_seeds:
  - 1000
  - 1001
  - 1002
  train_steps: 400000
  algo: null
  human_num: null
  human_nums:
  - 5
  - 10
  - 15
  - 20
  episodes: null
  workers: 2
  timeout_s: 7200
  cache_dir: runs/final_eval
  methods:
    crowdnav:
      label: CrowdNav++
      reward: builtin:crowdnav
      policy: null
      train_steps: null
    dsrnn:
      label: DS-RNN
      reward: builtin:crowdnav_nopred
      policy: dsrnn_laptop
      train_steps: 50000
    evonav:
      label: EvoNav
      reward: file:out/stage3/{setting}/best/reward.py
      policy: null
      train_steps: null
    eureka:
      label: Eureka
      reward: file:out/eureka/{setting}/best/reward.py
      policy: null
      train_steps: null
    card:
      label: CARD
      reward: file:out/card/{setting}/best/reward.py
      policy: null
      train_steps: null
table_main:
  human_num: 20
  paper_values: evonav/report/paper_table1.csv
eureka:
  iterations: 2
  samples: 2
  context: iteration
card:
  iterations: 2
  threshold: 0.8
  bank_episodes: 20
  skip_training_on_tpe_fail: true
  log_points: 5
  log_interval: 10
  max_tries: 3
llm:
  proposer: offline
  mode: auto
  base_url: null
  model: null
  temperature: 1.0
  max_tokens: 4096
  max_attempts: 3
  offline_library: expert
  prices: {}
ablation:
  human_num: 20
  rows:
  - crowdnav
  - stage1
  - stage1_2
  - full
  paper_values: evonav/report/paper_ablation.csv
proxy_consistency:
  finalists: 8
  select: top
  stage2:
    train_steps: 40000
    eval_episodes: 50
    train_seeds:
    - 0
    - 1
  stage3:
    train_steps: 100000
    eval_episodes: 100
    train_seeds:
    - 0
    - 1
  top_k: 3
  bootstrap: 2000
  workers: 2
  cache_dir: runs/proxy_consistency
behaviour:
  setting: null
  human_num: null
  train_seed: null
  scan: null
  compare:
  - crowdnav
  - evonav
  policies:
  - crowdnav
  - evonav
  - orca
  - social_force
  differing: 3
  random: 2
  seed: 0
  gifs: 1
overview:
  analyses:
  - ablation
  - proxy_consistency
  - llm_comparison
  - cost
  - behaviour
llm_comparison:
  stages: 1
  setting: null
  reach_timeout_s: 3
  baseline: crowdnav
  paper_values: evonav/report/paper_llm_comparison.csv
  runs:
  - label: offline-expert
    size: null
    proposer: offline
    offline_library: expert
    base_url: null
    model: null
    temperature: 1.0
    transcript: null
  - label: offline-neutral
    size: null
    proposer: offline
    offline_library: neutral
    base_url: null
    model: null
    temperature: 1.0
    transcript: null
cost:
  settings: null
  prices:
    gpu_per_hour: 0.5
    cpu_per_hour: 0.04
    prompt_per_1m: 0.2917
    completion_per_1m: 0.2917
  paper_values: evonav/report/paper_cost.csv
