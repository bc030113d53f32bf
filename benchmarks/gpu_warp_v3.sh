#!/usr/bin/env bash
# The gpu cold-start goals on one GPU, after the warp-lang stage (../shared/gpu/README.md), in two short calls:
#   bash benchmarks/gpu_warp_v3.sh OUTDIR cold   MJX-Warp's cold start: a training run's launch
#        to the end of its first 50-tick chunk (4096 worlds), with a bare cache, then warm
#   bash benchmarks/gpu_warp_v3.sh OUTDIR tp [sizes...]   full-tick throughput of warp (WARP
#        and WARP_STAGED graph modes, or those in $GRAPHS) and jax at 4096-65536 worlds (default
#        sizes); SPLIT=1 also times the physics and the Q-update alone (throughput.py --split)
#   bash benchmarks/gpu_warp_v3.sh OUTDIR profile [size]   where MJX-Warp's tick goes: the
#        physics with sensors, solver or contacts turned off (benchmarks/profile_step.py),
#        at 32768 worlds unless given; ONLY="word ..." times only the variants named so
#        (profile_step.py --only; e.g. ONLY="no buffers": sensors, solve and contacts off, and
#        the buffer caps, none of which builds new kernels); then the Newton iterations per
#        world and the slowest world's per step (--solver-iterations)
#   bash benchmarks/gpu_warp_v3.sh OUTDIR trace [sizes...]   where a physics step's GPU time
#        goes, function by function, from MuJoCo Warp's own CUDA events, and each function's
#        fixed and per-world parts (benchmarks/step_trace.py; 8192 32768 65536 worlds unless
#        given; its kernels are the training tick's: prebuilt by `prebuild --arch 90`);
#        JACOBIAN=sparse traces the same rows stored sparse (`step_trace.py --prebuild 90
#        --jacobian sparse` builds its kernels); UNROLLED=1 launches the solve's iterations
#        one by one, so that the trace sees inside the solve (no new kernels)
# PREBUILT=FILE (a tar.xz of a cache's warp/ directory, e.g. from `python -m mjx_flipper.prebuild`
# and `profile_step.py --prebuild`, built without a GPU) is unpacked into the cache first; the
# call then also prints how many CUDA binaries the GPU still built.
# Each row is printed (the filter is line-buffered) and written under OUTDIR as it is measured:
# a cut call keeps its rows, on screen and on disk.
set -u
out=$(realpath -m "${1:-benchmarks/out}")
part=${2:-cold}; shift 2 || true
sizes=${*:-4096 16384 32768 65536}
mkdir -p "$out"
export MJX_FLIPPER_CACHE=$(realpath -m "${MJX_FLIPPER_CACHE:-/tmp/mfc}")
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee -a "$out/gpu.txt"
. "$(dirname "$0")/gpu_lib.sh"
if [ -n "${PREBUILT:-}" ]; then unpack_prebuilt "$PREBUILT" "$MJX_FLIPPER_CACHE" || exit 3; fi
shipped=$(cuda_binaries "$MJX_FLIPPER_CACHE")
trap 'echo "CUDA binaries: $shipped in the cache at the start, $(( $(cuda_binaries "$MJX_FLIPPER_CACHE") - shipped )) built on the GPU" | tee -a "$out/binaries.txt"' EXIT
if [ "$part" = cold ]; then
  for k in bare warm; do
    s=$(date +%s%N)
    timeout 200 python3 -m mjx_flipper.train --backend mjx --physics-impl warp --terrain mix \
      --state-spec tuned --num-envs 4096 --steps 50 --heldout-every 0 --no-progress \
      --out "/tmp/cold_$k" 2>&1 | quiet | tail -3
    echo "cold_start,$k,$(( ($(date +%s%N) - s) / 1000000 )) ms" | tee -a "$out/cold_start.csv"
  done
elif [ "$part" = profile ]; then
  cd "$(dirname "$0")"
  timeout 400 python3 profile_step.py --physics-impl warp --num-envs ${1:-32768} --ticks 10 \
    ${ONLY:+--only $ONLY} --solver-iterations --results "$out/profile.md" 2>&1 | quiet \
    | tee -a "$out/profile.log"
elif [ "$part" = trace ]; then
  cd "$(dirname "$0")"
  timeout 300 python3 step_trace.py --num-envs ${*:-8192 32768 65536} --steps 20 \
    ${JACOBIAN:+--jacobian $JACOBIAN} ${UNROLLED:+--unrolled-solve} --csv "$out/trace.csv" --results "$out/trace.md" 2>&1 | quiet | tee -a "$out/trace.log"
else
  cd "$(dirname "$0")"
  timeout 400 python3 throughput.py --backend mjx --physics-impl warp jax \
    --graph-mode ${GRAPHS:-WARP WARP_STAGED} --num-envs $sizes --ticks 10 --state-spec tuned \
    ${SPLIT:+--split} --out "$out/tp" 2>&1 | quiet
fi
