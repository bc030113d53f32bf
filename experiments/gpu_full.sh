#!/usr/bin/env bash
# Full-mode experiments in one device call (about 10 minutes on an H100/H200), three processes
# sharing the GPU; then the generalization map from the scaled table. Usage:
#   bash experiments/gpu_full.sh OUTDIR
# OUTDIR gets results.tar.gz (reports, tables, CSVs, PNGs; no checkpoints) and memory results.
set -u
out=$(realpath -m "${1:-experiments/out}")
work=/tmp/mjx_flipper_experiments
mkdir -p "$out" "$work"
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-/tmp/jax_cache}
export XLA_PYTHON_CLIENT_MEM_FRACTION=0.3  # Three processes share the GPU.
cd "$(dirname "$0")/.."
run() { timeout "$1" "${@:2}" 2>&1 | grep -v -i warp; }
run 540 python3 experiments/reproduce_paper.py --num-envs 256 --out "$work/reproduce_paper" \
  > "$work/reproduce_paper.log" &
run 420 python3 experiments/scale_up.py --scaled-episodes 20000 --out "$work/scale_up" \
  > "$work/scale_up.log" &
scale_up=$!
run 240 python3 benchmarks/memory.py --num-envs 4096 16384 --specs tiny paper --out "$out" \
  --results "$out/RESULTS_memory.md" > "$work/memory.log" &
wait $scale_up
run 150 python3 experiments/generalization_map.py --checkpoint "$work/scale_up/scaled" \
  --out "$work/generalization_map" > "$work/generalization_map.log"
wait
tar -czf "$out/results.tar.gz" -C "$work" --exclude=checkpoints --exclude='*.npy' .
tail -n 30 "$work"/*.log
