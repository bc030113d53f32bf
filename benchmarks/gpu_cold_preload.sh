#!/usr/bin/env bash
# The gpu cold-start goals: a bare machine's launch to the first training chunk with MuJoCo Warp's kernel
# modules preloaded in parallel (the default) and without (MJX_FLIPPER_WARP_PRELOAD=0), each
# from an empty cache, then warm. After the warp stage of ../shared/gpu/README.md:
#   bash benchmarks/gpu_cold_preload.sh OUTDIR [ROW ...]
# ROWs (default: bare_preload warm_preload bare_serial, in this order; prebuilt when named); name
# a few to keep one device call short (the caches live in /tmp, so later calls on a warm machine may
# go on). prebuilt: an empty JAX cache and the Warp kernels `python -m mjx_flipper.prebuild`
# built without a GPU, unpacked from $PREBUILT (a tar.xz of a cache's warp/ directory); the
# row also counts the CUDA binaries the run still had to build; warm_prebuilt runs again on
# that cache.
set -u
out=$(realpath -m "${1:-benchmarks/out}")
mkdir -p "$out"
. "$(dirname "$0")/gpu_lib.sh"
run() {  # name, cache dir, preload 0/1
  s=$(date +%s%N)
  MJX_FLIPPER_CACHE=$2 MJX_FLIPPER_WARP_PRELOAD=$3 timeout 200 python3 -m mjx_flipper.train \
    --backend mjx --physics-impl warp --terrain mix --state-spec tuned --num-envs 4096 \
    --steps 50 --heldout-every 0 --no-progress --out "/tmp/cold_$1" 2>&1 | quiet | tail -1
  echo "$1,preload=$3,$(( ($(date +%s%N) - s) / 1000000 )) ms" | tee -a "$out/cold_preload.csv"
}
shift
rows=${*:-bare_preload warm_preload bare_serial}
nvidia-smi --query-gpu=name --format=csv,noheader | sed 's/^/gpu: /' | tee -a "$out/cold_preload.csv"
for r in $rows; do
  case $r in
    bare_preload) run bare_preload /tmp/c1 1 ;;
    warm_preload) run warm_preload /tmp/c1 1 ;;
    bare_serial) run bare_serial /tmp/c2 0 ;;
    prebuilt)
      unpack_prebuilt "${PREBUILT:?set PREBUILT to the prebuilt tar.xz}" /tmp/c3 || exit 3
      before=$(cuda_binaries /tmp/c3); run prebuilt /tmp/c3 1
      echo "prebuilt,binaries shipped $before, built on the GPU $(( $(cuda_binaries /tmp/c3) - before ))" | tee -a "$out/cold_preload.csv" ;;
    warm_prebuilt) run warm_prebuilt /tmp/c3 1 ;;  # After prebuilt: its cache, now warm.
    *) echo "unknown row $r" >&2; exit 2 ;;
  esac
done
