# Each stage runs its notebook through papermill; the notebook calls evonav.stages.<name>.run.
# DVC deletes a stage's outs before running it, and papermill does not create folders: hence mkdir -p.
stages:
  system:
    cmd: mkdir -p out/system && papermill --log-level WARNING notebooks/system.ipynb out/system/system.ipynb
      -p params_path params.yaml -p outdir out/system
    deps:
      - notebooks/system.ipynb
      - evonav/stages/system.py
      - evonav/runrecord.py
    params:
      - preset
    outs:
      - out/system
