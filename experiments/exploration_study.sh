# The exploration study on one GPU: which Boltzmann temperature (eq. 2's T) keeps a table from
# locking in early. Each T is one run of a population of K members all at that T (member k's
# worlds and noise are its own, so K members are K seeds of the one-table command on
# NUM_ENVS / K worlds and EPISODES / K episodes), every member scored on the validation stream
# at the end and exported; score the tables after with experiments/score_tables.py.
# Runs that differ only by T share one compilation (the members' T is data, not code).
#   [BACKEND=cpu] [VALIDATION_STAIRS=8] [EXTRA_FLAGS=...] \
#     bash experiments/exploration_study.sh OUT K NUM_ENVS EPISODES T...
# By default MJX-Warp on a GPU (mujoco, mujoco-mjx and warp-lang importable: the GPU machine's
# ../shared/gpu/README.md); BACKEND=cpu runs MuJoCo C on the CPU cores instead.
# Each run shows its progress bar (with an ETA) on stderr and its summary on stdout.
set -uo pipefail
out=$1 k=$2 envs=$3 episodes=$4; shift 4
source benchmarks/gpu_lib.sh
new_or_empty_out "$out" || exit 2
mkdir -p "$out/tables"
backend="--backend mjx --physics-impl warp"
[ "${BACKEND:-mjx}" = cpu ] && backend="--backend cpu"
echo "temperature,population,num_envs,episodes,wall_s,member,validation_success,stairs" \
  > "$out/runs.csv"
for t in "$@"; do
  run=$(mktemp -d /tmp/explore_XXXXXX)/T$t
  temps=$(python3 -c "print(','.join(['$t'] * $k))")
  t0=$(date +%s.%N)
  python3 -m mjx_flipper.train $backend --terrain mix --state-spec tuned \
    --agent tuned --schedule mixed --num-envs "$envs" --episodes "$episodes" --seed 0 \
    --population "$k" --member-temperatures "$temps" --validate-every 0 --heldout-every 0 \
    --validation-stairs "${VALIDATION_STAIRS:-8}" \
    ${EXTRA_FLAGS:-} --out "$run" | quiet | grep -v "^$" | tail -2
  wall=$(python3 -c "import time; print(f'{time.time() - $t0:.1f}')")
  for m in $(seq 0 $((k - 1))); do
    python3 -m mjx_flipper.export --checkpoint "$run" --member "$m" \
      --out "$out/tables/T${t}_m${m}.npz" >/dev/null
  done
  # The end-of-run scores: the last K rows of validation.csv.
  tail -n "$k" "$run/validation.csv" | while IFS=, read -r _ m v n _ _; do
    echo "$t,$k,$envs,$episodes,$wall,$m,$v,$n"
  done | tee -a "$out/runs.csv"
done
echo "wrote $out/runs.csv and $out/tables/ (score them with experiments/score_tables.py)"
