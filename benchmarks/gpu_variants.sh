#!/usr/bin/env bash
# The learning study's variants at GPU scale, in one device call: each trains for BUDGET s on
# NUM_ENVS worlds (`time_to_skill.py`, held-out greedy success scored in the batched backend on
# the suite's first 32 + 32 stairs; the climbable subset is computed once and shared).
# Usage: [EPISODES=4000] [HELDOUT=32] bash benchmarks/gpu_variants.sh OUTDIR NUM_ENVS BUDGET VARIANT...
#   VARIANT: a name of experiments/learning_study.py's VARIANTS; EPISODES: the run length its
#   schedules (alpha decay) are set for. The climbable subset is cached in OUTDIR: use a fresh
#   OUTDIR after changing the robot.
set -u
out=$(realpath -m "$1"); envs=$2; budget=$3; shift 3
mkdir -p "$out"
nvidia-smi --query-gpu=name --format=csv,noheader
cd "$(dirname "$0")"
for v in "$@"; do
  flags=$(python3 -c "import sys; sys.path.insert(0, '../experiments'); import learning_study as s; print(' '.join(s.VARIANTS[sys.argv[1]](int(sys.argv[2]))))" "$v" "${EPISODES:-4000}") || exit 1
  echo "== $v: $flags"
  timeout $((budget + 150)) python3 time_to_skill.py --backend mjx --physics-impl jax --num-envs "$envs" \
    --heldout-stairs "${HELDOUT:-32}" --eval-every $((budget / 2)) --budget-s "$budget" --out "$out" \
    --climbable-cache "$out/climbable.npy" $flags 2>&1 \
    | grep -v -i warp | tail -4
  mv "$out/time_to_skill.csv" "$out/${v//+/_}_$envs.csv" 2>/dev/null
done
