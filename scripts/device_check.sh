#!/usr/bin/env bash
# The device checks of a session that is lent a GPU, as one call of ~8 minutes.
#
#   here, once:   bash scripts/device_check.sh --prepare
#                 (downloads the wheels the device image lacks into .wheels/, git-ignored)
#   device tool:  run  command="bash scripts/device_check.sh"  carry=[".wheels"]  timeout_s=570
#
# It writes into $OUT (the device tool's folder; /tmp/device_check elsewhere):
#   env.txt          GPU, torch and pipspose versions
#   gpu_tests.txt    `pytest -m gpu --device cuda`: the CUDA path (training on the device,
#                    checkpoints loading on a CPU, device estimates = CPU estimates)
#   throughput.jsonl benchmarks/train_throughput.py on cuda at tiny, cpu and paper sizes
#                    (steps/s of every stage: what sizes a `paper` run's GPU hours)
# Each step has its own time limit, so one that hangs leaves the others' results.
set -uo pipefail
cd "$(dirname "$0")/.."
# The device image (Python 3.12, torch with CUDA) lacks these pipspose dependencies.
WHEELS="trimesh manifold3d plotly"
if [ "${1:-}" = "--prepare" ]; then
  python3 -m pip download --dest .wheels --no-deps --only-binary=:all: --python-version 3.12 \
    --platform manylinux2014_x86_64 --platform manylinux_2_28_x86_64 $WHEELS
  EXCLUDE=$(git rev-parse --git-path info/exclude)
  mkdir -p "$(dirname "$EXCLUDE")"
  grep -qx '/.wheels/' "$EXCLUDE" 2>/dev/null || echo '/.wheels/' >> "$EXCLUDE"
  du -sh .wheels
  exit 0
fi
OUT=${OUT:-/tmp/device_check}
mkdir -p "$OUT"
T0=$(date +%s)
step() { echo "=== $1 at +$(( $(date +%s) - T0 )) s" | tee -a "$OUT/steps.txt"; }

step install
python3 -m pip install --no-index --no-deps .wheels/*.whl > "$OUT/pip.txt" 2>&1
python3 -m pip install --no-index --no-deps --no-build-isolation -e . >> "$OUT/pip.txt" 2>&1 \
  || echo "pip install -e . failed (see pip.txt); using PYTHONPATH=src" | tee -a "$OUT/steps.txt"
export PYTHONPATH=$PWD/src${PYTHONPATH:+:$PYTHONPATH}
{
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv
  python3 -c "import torch, pipspose; print('torch', torch.__version__, 'cuda', torch.cuda.is_available(), 'pipspose', pipspose.__file__)"
} > "$OUT/env.txt" 2>&1

step gpu_tests
timeout 200 python3 -m pytest -q -p no:cacheprovider -m gpu --device cuda tests \
  > "$OUT/gpu_tests.txt" 2>&1
echo "rc $?" >> "$OUT/gpu_tests.txt"

step data
timeout 90 python3 -m pipspose data synth --preset tiny --format nocs --out /tmp/dc_data \
  --workers 8 --no-progress > "$OUT/data.txt" 2>&1

step throughput
timeout 220 python3 benchmarks/train_throughput.py --data /tmp/dc_data --device cuda \
  --presets tiny,cpu,paper --objects 16 --steps 5 --warmup 2 --threads 4 --json \
  > "$OUT/throughput.jsonl" 2> "$OUT/throughput.err"
echo "rc $?" >> "$OUT/throughput.err"
step done
