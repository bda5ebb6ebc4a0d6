#!/usr/bin/env bash
# GPU check (issue 11): run as is on a machine with (or without) a CUDA GPU.
#
#     bash benchmarks/gpu_check.sh            # device from torch: cuda when available, else cpu
#     DEVICE=cpu bash benchmarks/gpu_check.sh # force a device
#
# 1. prints torch / CUDA facts;
# 2. runs the training-based stages of the smoke pipeline (collect, stage1, stage2, stage3) with
#    stage2.device = stage3.device = $DEVICE into out/gpu_check/ (its own params file; the
#    repository's params.yaml and out/ folders are not touched);
# 3. measures PPO training throughput (env-steps/s) at laptop and paper width on $DEVICE next to
#    the same rows on the CPU in the same run (benchmarks/training_throughput.py --device);
# 4. dict vs flat observations (the flat_obs option) on $DEVICE (benchmarks/flat_obs.py --quick);
# 5. fp32 vs bf16 autocast (the bf16 option) on $DEVICE, both widths (benchmarks/bf16.py --quick).
# Without CUDA everything runs on the CPU and says so (exit status 0).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
[ -x "$PY" ] || PY=python
export PYTHONHASHSEED=0 MPLBACKEND=Agg TMPDIR=${TMPDIR:-$PWD/.tmp}
mkdir -p "$TMPDIR"

CUDA=$("$PY" -c "import torch; print(int(torch.cuda.is_available()))")
if [ -z "${DEVICE:-}" ]; then
  if [ "$CUDA" = 1 ]; then DEVICE=cuda; else DEVICE=cpu; fi
fi
"$PY" - <<'EOF'
import torch
print(f"torch {torch.__version__}; CUDA build {torch.version.cuda}; available {torch.cuda.is_available()}")
for i in range(torch.cuda.device_count()):
    print(f"  cuda:{i} {torch.cuda.get_device_name(i)}")
EOF
if [ "$DEVICE" = cpu ] && [ "$CUDA" = 0 ]; then
  echo "no CUDA device: falling back to the CPU for every step below (README: GPU)"
fi
echo "device: $DEVICE"

OUT=out/gpu_check
rm -rf "$OUT" && mkdir -p "$OUT"
"$PY" - "$OUT" "$DEVICE" <<'EOF'
import sys, yaml
from evonav.params import load_preset
out, dev = sys.argv[1], sys.argv[2]
p = load_preset("smoke")
p["stage1"]["dataset"] = f"{out}/data"
p["stage2"]["input"] = f"{out}/stage1/population.json"
p["stage3"]["input"] = f"{out}/stage2/population.json"
for s in ("stage2", "stage3"):
    p[s]["device"] = dev
yaml.safe_dump(p, open(f"{out}/params.yaml", "w"), sort_keys=False)
EOF
t0=$(date +%s)
"$PY" -m evonav.cli stage collect --params "$OUT/params.yaml" --outdir "$OUT/data"
for s in stage1 stage2 stage3; do
  "$PY" -m evonav.cli stage "$s" --params "$OUT/params.yaml" --outdir "$OUT/$s"
done
echo "smoke pipeline (collect, stage1-3) on $DEVICE: $(( $(date +%s) - t0 )) s"
"$PY" - "$OUT" <<'EOF'
import json, pathlib, sys
out = pathlib.Path(sys.argv[1])
devs = set()
for f in out.glob("stage[23]/**/train_result.json"):
    devs.add(json.loads(f.read_text()).get("device"))
print(f"devices recorded by the trainings: {sorted(d for d in devs if d)}")
EOF

ROWS=laptop,laptop_ref,paper_ff,paper_ff_ref
if [ "$DEVICE" != cpu ]; then
  "$PY" benchmarks/training_throughput.py --rows "$ROWS" --device "$DEVICE" --also-cpu
else
  "$PY" benchmarks/training_throughput.py --rows "$ROWS" --quick
fi
# the flat observation option (stage2/stage3 flat_obs): dict vs flat training throughput on $DEVICE
"$PY" benchmarks/flat_obs.py --quick --device "$DEVICE"
# the bf16 autocast option (stage2/stage3 bf16): fp32 vs bf16 training throughput on $DEVICE
"$PY" benchmarks/bf16.py --quick --repeats 2 --device "$DEVICE" --extractor
