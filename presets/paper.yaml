# evonav parameters, grouped by stage. This file is the "paper" preset (the paper appendix values; GPU-scale).
# Switch preset with:  evonav preset smoke|laptop|paper   (copies presets/<name>.yaml over params.yaml)
preset: paper
seed: 0

sim:                      # evonav.sim.SimConfig fields (CrowdNav++ values unless noted)
  human_num: 20
  max_human_num: 20

eval:                     # evaluation of classical and trained policies on the fixed seed manifest
  episodes: 500
  human_num: 20

baselines_classical:
  settings: [random, no_random]
  policies: [orca, social_force]
  gifs: 2

llm:
  proposer: offline       # offline | openai
  mode: auto              # record | replay | auto
