#!/usr/bin/env bash
# The GPU benchmark measurement in one device call (see ../shared/gpu/README.md for the wheels).
# Usage: bash benchmarks/gpu_suite.sh OUTDIR   (about 9 minutes on an H100/H200)
set -u
out=$(realpath -m "${1:-benchmarks/out}")
mkdir -p "$out"
res="$out/RESULTS_gpu.md"
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-/tmp/jax_cache}
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
cd "$(dirname "$0")"
run() { timeout "$1" "${@:2}" 2>&1 | grep -v -i warp; }
run 130 python3 profile_step.py --num-envs 4096 --ticks 10 --results "$res"
run 220 python3 time_to_skill.py --backend mjx --num-envs 4096 --eval-envs 512 \
  --eval-every 25 --budget-s 100 --out "$out" --results "$res"
run 130 python3 throughput.py --backend mjx --num-envs 4096 16384 32768 --ticks 10 --split \
  --out "$out" --results "$res"
run 70 python3 vs_cpu.py --mjx-envs 4096 --cpu-envs 256 --ticks 20 --results "$res"
run 40 python3 memory.py --num-envs 4096 --specs tiny paper --out "$out" --results "$res"
cat "$res"
