#!/usr/bin/env bash
# Physics v2 on the GPU: MJX-Warp vs MJX-JAX full training tick, and vs MuJoCo C on the same
# host, in one short call. Run after the warp-lang stage (../shared/gpu/README.md); usage:
#   bash benchmarks/gpu_warp.sh OUTDIR [sizes...]      (default sizes: 8192 4096 16384 32768)
# Rows are appended to OUTDIR/throughput.csv as each is measured, so a cut call keeps them.
set -u
out=$(realpath -m "${1:-benchmarks/out}"); shift || true
sizes=${*:-8192 4096 16384 32768}
mkdir -p "$out"
res="$out/RESULTS_gpu.md"
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-/tmp/jax_cache}
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
cd "$(dirname "$0")"
run() { timeout "$1" "${@:2}" 2>&1 | grep -v "^Module \|^Warp \|CUDA Toolkit\|Devices:\|\"cpu\"\|\"cuda:0\"\|Kernel cache\|/root/.cache"; }
for n in $sizes; do
  run 150 python3 throughput.py --backend mjx --physics-impl warp --num-envs "$n" --ticks 10 \
    --out "$out" --results "$res"
done
run 150 python3 throughput.py --backend mjx --physics-impl jax --num-envs 8192 --ticks 10 \
  --out "$out" --results "$res"
run 150 python3 vs_cpu.py --physics-impl warp --mjx-envs 8192 --cpu-envs 256 --ticks 10 \
  --results "$res"
cat "$res"
