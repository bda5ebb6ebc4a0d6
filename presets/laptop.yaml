# evonav parameters, grouped by stage. This file is the "laptop" preset (the default params.yaml; a 2-core CPU machine; measured stage times in README "Run time").
# Switch preset with:  evonav preset smoke|laptop|workstation|paper   (copies presets/<name>.yaml over params.yaml)
preset: laptop
seed: 0
settings: [random, no_random]        # the settings the search and final-evaluation stages run in (DVC foreach)
machine:                  # what this preset is sized for (a 2-core CPU machine, no GPU); read only by `evonav plan` (its hour estimates)
  cores: 2
  gpus: 0

sim:                      # evonav.sim.SimConfig overrides on top of each setting's preset (CrowdNav++ values)
  human_num: 20
  max_human_num: 20

eval:                     # evaluation of classical and trained policies on the fixed test manifest
  episodes: 500           # E of the SF / ORCA rows (test manifest), as final_eval.episodes for the learned rows (issue 26: E = 500 at every preset but smoke)
  human_num: 20
  batch_size: 128         # env slots stepped together in every trained-policy evaluation (speed and memory only: results do not depend on it)

baselines_classical:      # the SF and ORCA rows of the main table
  settings: [random, no_random]
  policies: [orca, orca_frozen, social_force]   # orca_frozen: ORCA with CrowdNav++'s frozen robot-ORCA radii
  gifs: 2

collect:                  # the Stage I dataset: M scenarios x N_traj trajectories per setting
  scenarios: 100          # M
  trajectories: 10        # N_traj (behaviour mix cycled, see evonav.data.behaviours)
  batch_size: 32

search:                   # one search budget for the reward-design methods (evonav.search.budget; docs/fidelity.md "Equal search compute")
  budget: equal           # equal: EvoNav (Stage II + III), Eureka and CARD each train <= budget_env_steps, within one training of it (Eureka's and CARD's counts derived from it) | published: eureka/card keep their iterations x samples below (labelled in the cost table)
  budget_env_steps: 12017664   # env-steps of training (each training's K in whole rollouts) = EvoNav's own schedule at this preset: Stage II 8 x 1 x 1 x 501,760 + Stage III 2 x 2 x 1 x 2,000,896 (K in whole PPO rollouts of 2,048) (null = that schedule); gives Eureka 6 samples (2 + 2 + 2), CARD 6 iterations

sandbox:                  # OS confinement of every process that runs LLM-written reward code (docs/security.md)
  require: auto           # auto: use the layers this system offers, record which in run.json | strict: refuse without all
  uid_base: 300000        # when run as root: each candidate process runs as uid_base + its worker slot

stage1:                   # evolution via analytical rules
  dataset: data/trajectories/{setting}
  scenarios: null          # use the first M' scenarios (null = all)
  population: 8           # N
  generations: 10          # G1
  elites: 1
  mutation: 0.5           # fractions of the N - elites offspring slots
  crossover: 0.25
  restart: 0.25
  max_repairs: 2
  on_few_valid: fail      # fewer valid candidates than stage2.population: fail (with the reasons) | continue (hand on the valid ones)
  workers: 2              # sandbox worker processes
  budget_s: 120           # CPU-time budget per candidate evaluation (s; wall-clock backstop: sandbox wall_factor x this)
  rules:
    key: [succeeded, not_collided, progress]   # tiers: reached goal > still going > collided; within a tier by progress (K1, chosen out of sample: benchmarks/results/rules_key_oos.md, docs/score1.md; K6 was [succeeded, not_collided, progress, neg_intrusion, min_gap, neg_time] with bins {progress: 1.0, neg_intrusion: 0.5, min_gap: 0.1})
    bins: {}                # floor widths per component (m, s, m), e.g. {progress: 1.0}: near-ties of a component let the next one decide
    progress_bin: 0.0
    constant_reward_score: 0.0

stage2:                   # proxy rollouts: the Stage III recipe at a quarter of its budget (issue 27: the fidelity chosen by measurement, benchmarks/results/fidelity_sweep/table.md)
  input: out/stage1/{setting}/population.json
  population: 8           # the top candidates of Stage I that enter (null = all N)
  rounds: 1               # G2 (laptop: 1 = Stage II selects the finalists at the measured fidelity, no edit rounds; each round costs every method 4.0M env-steps under the equal budget; rounds 4 = budget 24,059,904, docs/fidelity.md "Fidelity sweep")
  train_steps: 500000    # K2 env-steps per training (fidelity sweep, 16 rewards, this recipe on the stage2 manifest: Spearman with the 2M Stage III outcome 0.64 [0.14, 0.93] for seed 0, the default, 0.49 [-0.05, 0.85] for the mean of seeds 0 and 1; the A2C proxy at 40k: 0.40 [-0.08, 0.75])
  algo: ppo_crowd_e1      # the Stage III recipe (the A2C proxy, a2c_proxy / proxy_a2c at H 5, predicted weakly at every K, E, seed count and horizon measured)
  policy: crowdnav_laptop_w64
  human_num: 20           # crowd size of the evaluation (and of training without a crowd schedule; null = eval.human_num)
  crowd: "0:5;20%:10;40%:20"   # training crowd curriculum, as stage3's (percentages of K2: 20 humans from 200k of 500k)
  train_seeds: [0]
  eval_episodes: 50       # E2 (stage2 seed manifest)
  horizon_steps: null     # null = full-length episodes (Stage III's evaluation); a number = T_short: the evaluation horizon of Stage II (PL, ITR and SD are measured over the first T_short steps, as always)
  outcome_horizon: full   # full: an episode still running at T_short is played on to the full episode length for its outcome, so SR CR TR NT and the selection score count real timeouts (one full-length evaluation; docs/fidelity.md "Stage II's T_short") | short: it counts as a timeout at T_short (the evaluation before)
  workers: 2             # parallel trainings (process backend)
  backend: process        # process | ray (in the lock; cluster: ray_address, docs/ray.md)
  ray_address: null       # null = start a local Ray instance
  device: cpu             # torch device of trainings and evaluation: cpu | cuda | auto (README: GPU)
  flat_obs: false         # train on one flat float32 observation vector (speed only: same network, same weights; docs/fidelity.md)
  bf16: false             # bf16 autocast of the attention extractor in training (changes the numbers: in run keys when true; evaluation stays float32; docs/fidelity.md)
  timeout_s: 1800
  keep_rule: paired_se    # which version a lineage keeps after an edit (evonav.search.keep; docs/search_quality.md): paired_se = the edit only when its SR-CR gain over its parent, paired over the same episodes and training seeds, exceeds keep_z standard errors (else the parent; edits not kept are not ranked) | revert_z = the rule before (revert to the best when the latest is worse by > revert_z se; every version ranked)
  keep_z: 2.0             # paired_se margin in standard errors, one-sided (2: ~2.3 %; 1.645: 5 %)
  keep_seed_sd: 0.09      # sd of q = SR-CR across training seeds at this fidelity: the training noise, added to the paired se (fidelity sweep: 0.086 at the Stage III recipe at 250k, 0.081 at 2M, same episodes; used when rounds > 1)
  revert_z: 1.0           # keep_rule revert_z: a lineage reverts to its best version when the latest is worse by > revert_z standard errors of SR-CR

stage3:                   # full refinement (CrowdNav++-class attention policy, PPO)
  input: out/stage2/{setting}/population.json
  population: 2
  rounds: 2               # G3
  train_steps: 2000000    # K3 (issue 25: the 20-human recipe reaches SR 0.78 +- 0.02 at 20 humans by 2M, 3 seeds)
  algo: ppo_crowd_e1      # 128 envs x 16 steps, 1 epoch of 8 minibatches of 256 (docs/fidelity.md "Training at 20 humans")
  policy: crowdnav_laptop_w64   # the laptop network at width 64 (learns faster per env-step and per CPU-second than width 32 at 20 humans)
  human_num: 20           # crowd size of the evaluation that drives refinement and R3 (and of training without a crowd schedule; null = eval.human_num)
  crowd: "0:5;20%:10;40%:20"   # training crowd curriculum: 5 humans, 10 from 20 % of the env-steps, 20 from 40 % (null = every env at human_num)
  train_seeds: [0]
  eval_episodes: 100      # E3 (stage3 seed manifest), full-length episodes
  human_nums: [5, 10, 15, 20]
  workers: 2             # parallel trainings (process backend)
  backend: process        # process | ray (in the lock; cluster: ray_address, docs/ray.md)
  ray_address: null       # null = start a local Ray instance
  device: cpu             # torch device of trainings and evaluation: cpu | cuda | auto (README: GPU)
  flat_obs: false         # train on one flat float32 observation vector (speed only: same network, same weights; docs/fidelity.md)
  bf16: false             # bf16 autocast of the attention extractor in training (changes the numbers: in run keys when true; evaluation stays float32; docs/fidelity.md)
  timeout_s: 3600
  keep_rule: paired_se    # which version a lineage keeps after an edit (evonav.search.keep; docs/search_quality.md): paired_se = the edit only when its SR-CR gain over its parent, paired over the same episodes and training seeds, exceeds keep_z standard errors (else the parent; edits not kept are not ranked) | revert_z = the rule before (revert to the best when the latest is worse by > revert_z se; every version ranked)
  keep_z: 2.0             # paired_se margin in standard errors, one-sided (2: ~2.3 %; 1.645: 5 %)
  keep_seed_sd: 0.08      # sd of q = SR-CR across training seeds at this fidelity: the training noise, added to the paired se (fidelity sweep: 0.081 at this recipe, seeds 0 and 1 on the same 100 episodes, 16 rewards)
  revert_z: 1.0           # keep_rule revert_z: a lineage reverts to its best version when the latest is worse by > revert_z standard errors of SR-CR

final_eval:               # final-evaluation protocol (evonav.rl.protocol): the learned rows of the main table
  recipe: stage3          # training recipe group: null entries below take its train_steps / algo / human_num / human_nums / timeout_s
  train_seeds: [1000, 1001, 1002]   # fresh: disjoint from every search stage's train_seeds (checked)
  train_steps: null        # K env-steps per training = the final budget of every learned row (null = the recipe's K3, the selection budget); a method entry's train_steps departs from it (labelled in the tables)
  algo: null
  human_num: null         # training crowd size (null = recipe's)
  crowd: null             # training crowd schedule (null = recipe's: stage3.crowd)
  human_nums: [5, 10, 15, 20]   # H evaluated (held-out test manifest)
  episodes: 500           # E test episodes per row and H (the paper's E3; null = eval.episodes)
  workers: 2              # parallel trainings
  timeout_s: 7200          # per training (s); a guard only (null = recipe's)
  cache_dir: runs/final_eval   # run cache shared by every final-evaluation stage (outside DVC outs)
  methods:                # key -> row; reward builtin:<name> or file:<path with {setting}>; policy null = recipe's; budget_note: why an entry's train_steps departs from the final budget (generated into its table row label, e.g. "DS-RNN (equal CPU = 100k env-steps)")
    crowdnav: {label: CrowdNav++, reward: "builtin:crowdnav", policy: null, train_steps: null, budget_note: null}
    dsrnn: {label: DS-RNN, reward: "builtin:crowdnav_nopred", policy: dsrnn_laptop, train_steps: 490000, budget_note: equal CPU}   # K/4.1 of the final budget K3 = 2,000,000: ~ the CPU time of CrowdNav++ at K (4.1x per env-step at 20 humans against crowdnav_laptop_w64 with ppo_crowd_e1, benchmarks/results/recipe_throughput.txt; docs/fidelity.md "DS-RNN")
    evonav: {label: EvoNav, reward: "file:out/stage3/{setting}/best/reward.py", policy: null, train_steps: null, budget_note: null}
    eureka: {label: Eureka, reward: "file:out/eureka/{setting}/best/reward.py", policy: null, train_steps: null, budget_note: null}   # stage final_eureka
    card: {label: CARD, reward: "file:out/card/{setting}/best/reward.py", policy: null, train_steps: null, budget_note: null}         # stage final_card

table_main:               # the paper's Table 1 beside ours
  human_num: 20           # H of the main table (the paper's setting: 20 humans)
  paper_values: evonav/report/paper_table1.csv

eureka:                   # Eureka baseline; laptop/smoke = the published protocol x 1/18 in trainings (EvoNav Stage III's own factor: 4 of 72), Eureka 80 -> 4; trained with the stage3 recipe and train_steps
  iterations: 2           # I with search.budget: published (equal: derived from the budget); paper: 5 (the released config.yaml defaults differ: 1 x 3)
  samples: 2              # K reward samples per iteration, in both budget modes (paper: 16)
  context: iteration      # iteration (previous iteration's best, released code) | global (best so far)
  on_few_valid: fail      # no sample ever trained: fail (refuse, with the reasons) | continue (finish without a winner; final_eureka says so)

card:                     # CARD baseline; 10 x 1/18 iterations floored at 2 (the least that runs TPE); bank = 100 x stage3.eval_episodes factor
  iterations: 2           # with search.budget: published (equal: derived from the budget); paper preset: 10 (count unconfirmed; the released code declares reflection_num 10)
  threshold: 0.8          # TPE pass level
  bank_episodes: 20       # deterministic rollouts per trained policy (trajectory_num)
  skip_training_on_tpe_fail: true   # true = the paper's reading; false = the released code (trains anyway)
  log_points: 5           # process-feedback points over training
  log_interval: 10        # steps between lines of trajectory / preference feedback
  max_tries: 3            # Coder answers per iteration until the code is valid
  on_few_valid: fail      # no iteration ever scored: fail (refuse, with the reasons) | continue (finish without a winner; final_card says so)

llm:                      # proposer; see docs/llm.md for OpenAI-compatible servers
  proposer: offline       # offline | openai
  mode: auto              # record | replay | auto
  base_url: null
  model: null
  temperature: 1.0
  max_tokens: 4096
  timeout_s: 120          # per request (s)
  concurrency: 4          # requests in flight
  max_attempts: 3
  offline_library: expert  # offline proposer: expert (CrowdNav++ terms/constants, labelled offline-expert) | neutral (generic terms, random weights: the no-LLM ablation)
  prices: {}

ablation:                 # the paper's Table 2 (stage ablation): R1[0], R2[0], R3[0] and CrowdNav++ retrained + evaluated by final_eval (same recipe and run cache)
  human_num: 20           # H of the table (= table_main.human_num, the paper's 20 humans); must be one of final_eval.human_nums
  rows: [crowdnav, stage1, stage1_2, full]   # CrowdNav++, EvoNav (Stage I), (Stage I+II), (Full)
  paper_values: evonav/report/paper_ablation.csv

proxy_consistency:        # the proxy-consistency hypothesis: the top R1 candidates re-measured UNREFINED at Stage II and Stage III fidelity (stage recipes)
  finalists: 8            # top candidates of R1 (select: top / spread; a fixed set measures all of its rewards)
  select: fidelity_set    # top = the first `finalists` of R1 (the spec) | spread = evenly spaced ranks of R1 (Score1 saturates at the top) | fidelity_set / extended_set = the 16 / 32 fixed rewards of evonav.search.reward_set, spread over Score1 and behaviour, scored by Stage I's Score1 here (issue 27)
  stage2: {train_steps: 500000, eval_episodes: 50, train_seeds: [0, 1]}   # laptop default = stage2's own K2 and E2 (algo/policy/human_num/crowd/horizon: stage2's)
  stage3: {train_steps: 2000000, eval_episodes: 100, train_seeds: [0, 1]}   # laptop default = stage3's own K3 and E3 (algo/policy/human_num: stage3's); heavy: finalists x 2 seeds x K3
  top_k: 3                # top-k preservation for k = 1..top_k
  bootstrap: 2000         # seeded paired resamples of candidates for the 95 % interval of each rho
  workers: 2              # parallel trainings
  cache_dir: runs/proxy_consistency   # trainings + evaluations (outside DVC outs: analysis params do not retrain)
  store: runs/proxy_consistency/outcomes   # outcome store of every training (evonav.search.outcome_store): a reward code x recipe x seed measured before is read, not retrained (null = per-stage folders, no sharing)
  reuse: [benchmarks/results/fidelity_sweep/outcomes]   # read-only stores consulted too: the fidelity sweep's committed ground truth (its Stage III recipe = this stage's stage3 fidelity, w/ random)
behaviour:                # trajectories of trained and classical policies on the same held-out test scenarios (stage behaviour)
  setting: null           # null = the first of settings
  human_num: null         # H of the scan and the drawings (null = table_main.human_num)
  train_seed: null        # whose models are drawn (null = the first of final_eval.train_seeds)
  scan: null              # test seeds scanned, in manifest order (null = the final evaluation's E)
  compare: [crowdnav, evonav]                   # the pair whose outcomes must differ
  policies: [crowdnav, evonav, orca, social_force]
  differing: 3            # k: the first k scanned scenarios where the compared outcomes differ
  random: 2               # r: then r drawn with a seeded RNG from the rest
  seed: 0                 # RNG seed of that draw
  gifs: 1                 # the first gifs chosen scenarios get a GIF per policy

overview:                 # the last stage: every table and figure of the run in one place
  analyses: [ablation, proxy_consistency, llm_comparison, cost, behaviour, replication_table]   # issue-15 stages shown (missing ones say so)
llm_comparison:           # the paper's LLM comparison: the EvoNav search once per proposer configuration, each winner retrained and evaluated by the final protocol (docs/fidelity.md "LLM comparison")
  stages: 1               # search stages per configuration: 1 (Stage I, winner R1[0]) | 2 (I+II, R2[0]) | 3 (full search, Stage III's best)
  setting: null           # simulator setting (null = the first of settings)
  reach_timeout_s: 3      # a server that does not answer GET <base_url>/models in this time is reported "not run"
  baseline: crowdnav      # final_eval.methods key of the reference row
  paper_values: evonav/report/paper_llm_comparison.csv
  runs:                   # label (folder out/llm_comparison/runs/<label>), size, transcript (a recorded run folder to replay, null = record), then llm keys
    - {label: offline-expert, size: null, proposer: offline, offline_library: expert, base_url: null, model: null, temperature: 1.0, transcript: null}
    - {label: offline-neutral, size: null, proposer: offline, offline_library: neutral, base_url: null, model: null, temperature: 1.0, transcript: null}

replication:              # search-level replication (stage replication, one DVC entry per method): each method's whole search again with other search seeds, each winner retrained once by the final protocol (docs/fidelity.md "Search-level replication")
  methods: [evonav, eureka, card]   # final_eval.methods keys of the reward-design methods replicated (one entry each)
  setting: no_random       # simulator setting of every replicated search (null = the first of settings)
  search_seeds: [1, 2, 3]   # the top-level seed of each replicated search (0 is the main table's search)
  seed_stride: 100        # search seed s trains its search candidates with seeds t + seed_stride x s (t: stage2 / stage3 train_seeds)
  train_seed: null        # the one final training seed of every winner (null = the first of final_eval.train_seeds)
  human_num: null         # H of the replication table (null = table_main.human_num)
  concurrent_searches: null  # searches run side by side, each with its share of the workers (null = auto: 2 for CARD, which trains one candidate at a time; 1 for EvoNav and Eureka)

cost:                     # the paper's cost table (tab:cost_simple) from the recorded accounting of every stage (docs/fidelity.md "Cost")
  settings: null          # settings to tabulate (null = settings)
  prices:                 # GPU and token prices derived from the paper's cost table; cpu_per_hour is ours
    gpu_per_hour: 0.50    # $ per GPU-hour: $18.00 / 36 h (CARD) = $4.60 / 9.2 h (EvoNav)
    cpu_per_hour: 0.04    # $ per CPU-core-hour: our assumption (about one on-demand cloud vCPU), prices CPU-only runs
    prompt_per_1m: 0.2917 # $ per 1M tokens: $0.21 / 720K (EvoNav; CARD's 72K -> $0.021, printed $0.02); one blended rate
    completion_per_1m: 0.2917
  paper_values: evonav/report/paper_cost.csv
