# Shell helpers the GPU scripts source (benchmarks/gpu_*.sh).
# quiet: drops Warp's build and device chatter, line-buffered so a call cut by its time limit
# still prints the rows it measured.
quiet() { grep --line-buffered -v "^Module \|^Warp \|CUDA Toolkit\|Devices:\|\"cpu\"\|\"cuda:0\"\|Kernel cache"; }
# cuda_binaries CACHE: the CUDA binaries (CUBIN and PTX) in a cache's warp/ directory.
cuda_binaries() { find "$1/warp" -name "*.sm[0-9]*.cubin" -o -name "*.sm[0-9]*.ptx" 2>/dev/null | wc -l; }
# unpack_prebuilt FILE CACHE: kernels built without a GPU (a tar.xz of a cache's warp/
# directory, from `python -m mjx_flipper.prebuild` or `profile_step.py --prebuild`) into CACHE.
unpack_prebuilt() { mkdir -p "$2/warp" && tar -xJf "$1" -C "$2/warp"; }
# new_or_empty_out OUT: succeeds for a new or empty OUT, else says so (a study never writes
# over results it did not make).
new_or_empty_out() {
  if [ -e "$1" ] && [ -n "$(ls -A "$1" 2>/dev/null)" ]; then
    echo "error: $1 holds files; choose a new or empty directory" >&2; return 2
  fi
}
