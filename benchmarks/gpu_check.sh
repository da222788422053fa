#!/usr/bin/env bash
# The CUDA path on a machine with a GPU, in one go (docs/scale.md, "On a workstation with a GPU"):
#   1. the smoke preset trained with --device cuda, then resumed from its checkpoint on the CPU;
#   2. the device tests with CUDA (tests/test_devices.py, whose cuda cases skip on a CPU-only machine);
#   3. benchmarks/throughput.py with the learner on cpu and on cuda side by side (FetchPush and Hopper).
# Writes everything under OUT (default gpu_check/), with the card named in gpu.txt:
#   bash benchmarks/gpu_check.sh [OUT]
# Needs the project installed with a CUDA build of torch (make setup on a machine with nvidia-smi).
set -uo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-gpu_check}
mkdir -p "$OUT"
PY=${PYTHON:-.venv/bin/python}
status=0
step() { echo "== $1" | tee -a "$OUT/summary.txt"; shift; "$@" >>"$OUT/log.txt" 2>&1; rc=$?;
         echo "   rc=$rc" | tee -a "$OUT/summary.txt"; [ $rc -eq 0 ] || status=1; }

{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
  "$PY" -c "import torch; print('torch', torch.__version__, 'cuda', torch.version.cuda);
print(torch.cuda.get_device_name(0) if torch.cuda.is_available() else 'NO CUDA DEVICE')"; } >"$OUT/gpu.txt" 2>&1
cat "$OUT/gpu.txt"

step "smoke run, --device cuda" "$PY" recipes/edail_fetchpush.py --preset smoke --device cuda --logger none \
  --progress false --output-dir "$OUT/runs" --run-name smoke_cuda --checkpoint-interval 1024 --stop-at-frames 1024
step "the same run resumed on the CPU" "$PY" recipes/edail_fetchpush.py --resume "$OUT/runs/smoke_cuda/checkpoint.pt" \
  --device cpu --output-dir "$OUT/runs"
step "device tests with CUDA" "$PY" -m pytest -q tests/test_devices.py tests/test_golden.py
for task in fetchpush hopper; do
  step "throughput $task, cpu and cuda" "$PY" benchmarks/throughput.py --task "$task" --frames 8192 --repeats 2 \
    --device cpu,cuda --skip-raw --json "$OUT/throughput_$task.json"
done
grep -h -A6 "^block" "$OUT/log.txt" >"$OUT/throughput.txt" || true
echo "status $status; results in $OUT/" | tee -a "$OUT/summary.txt"
exit $status
