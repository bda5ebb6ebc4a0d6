# evonav parameters, grouped by stage. This file is the "laptop" preset (the default params.yaml).
# Switch preset with:  evonav preset smoke|laptop|paper   (copies presets/<name>.yaml over params.yaml)
preset: laptop
seed: 0

sim:                      # evonav.sim.SimConfig fields (CrowdNav++ values unless noted)
  human_num: 20
  max_human_num: 20

eval:                     # evaluation of classical and trained policies on the fixed seed manifest
  episodes: 100
  human_num: 20

baselines_classical:
  settings: [random, no_random]
  policies: [orca, social_force]
  gifs: 2

llm:
  proposer: offline       # offline | openai
  mode: auto              # record | replay | auto
