#!/usr/bin/env bash
# The whole GPU measurement in one device call (see ../shared/gpu/README.md for the wheels).
# Usage: bash benchmarks/gpu_suite.sh OUTDIR
set -u
out=${1:-benchmarks/out}
mkdir -p "$out"
res="$out/RESULTS_gpu.md"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
run() { timeout "$1" "${@:2}" 2>&1 | grep -v -i warp; }
run 200 python3 benchmarks/throughput.py --backend mjx --num-envs 4096 16384 --ticks 20 --split \
  --out "$out" --results "$res"
run 120 python3 benchmarks/vs_cpu.py --mjx-envs 4096 --cpu-envs 256 --ticks 20 --results "$res"
run 230 python3 benchmarks/time_to_skill.py --backend mjx --num-envs 4096 --eval-envs 512 \
  --eval-every 40 --budget-s 150 --out "$out" --results "$res"
cat "$res"
