#!/usr/bin/env bash
# The GPU benchmarks in device calls of at most 10 minutes (see ../shared/gpu/README.md for
# the wheels). Usage: bash benchmarks/gpu_suite.sh OUTDIR [physics|skill|one]
#   physics (default): throughput 4096-32768, MJX vs C, memory, profile  (about 8 minutes)
#   skill: time to 90 / 95 % held-out success over a 5-minute training budget (about 9 minutes)
#   one: when only one call can be had: skill over 4 minutes, then throughput and MJX vs C
set -u
out=$(realpath -m "${1:-benchmarks/out}")
part=${2:-physics}
mkdir -p "$out"
res="$out/RESULTS_gpu.md"
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-/tmp/jax_cache}
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
cd "$(dirname "$0")"
run() { timeout "$1" "${@:2}" 2>&1 | grep -v -i warp; }
if [ "$part" = one ]; then
  run 400 python3 time_to_skill.py --backend mjx --num-envs 4096 --heldout-stairs 32 --state-spec tuned \
    --eval-every 60 --budget-s 240 --out "$out" --results "$res"
  run 110 python3 throughput.py --backend mjx --num-envs 4096 16384 --ticks 10 --split \
    --out "$out" --results "$res"
  run 70 python3 vs_cpu.py --mjx-envs 4096 --cpu-envs 256 --ticks 20 --results "$res"
elif [ "$part" = skill ]; then
  run 560 python3 time_to_skill.py --backend mjx --num-envs 4096 --heldout-stairs 32 --state-spec tuned \
    --eval-every 75 --budget-s 300 --out "$out" --results "$res"
else
  run 120 python3 throughput.py --backend mjx --num-envs 4096 16384 32768 --ticks 10 --split \
    --out "$out" --results "$res"
  run 70 python3 vs_cpu.py --mjx-envs 4096 --cpu-envs 256 --ticks 20 --results "$res"
  run 90 python3 memory.py --num-envs 4096 16384 --specs tiny paper --out "$out" --results "$res"
  run 230 python3 profile_step.py --num-envs 4096 --ticks 10 --results "$res"
fi
cat "$res"
