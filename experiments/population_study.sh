# The population study on one GPU: the deploy command with `--population K` over seeds, each
# run's deployed table exported; score them after with experiments/score_tables.py.
#   [EXTRA_FLAGS="--heldout-every 0"] bash experiments/population_study.sh OUT K NUM_ENVS EPISODES SEED...
# Needs mujoco, mujoco-mjx and warp-lang importable (the GPU machine: ../shared/gpu/README.md).
# Each run shows its progress bar (with an ETA) on stderr and its summary on stdout.
set -uo pipefail
out=$1 k=$2 envs=$3 episodes=$4; shift 4
source benchmarks/gpu_lib.sh
new_or_empty_out "$out" || exit 2
mkdir -p "$out/tables"
echo "seed,population,num_envs,episodes,wall_s,deployed,validation" > "$out/runs.csv"
for seed in "$@"; do
  run=/tmp/pop_runs/k${k}_s${seed}
  t0=$(date +%s.%N)
  python3 -m mjx_flipper.train --backend mjx --physics-impl warp --terrain mix --state-spec tuned \
    --agent tuned --schedule mixed --num-envs "$envs" --episodes "$episodes" --seed "$seed" \
    --population "$k" ${EXTRA_FLAGS:-} --out "$run" | quiet | grep -v "^$" | tail -3
  wall=$(python3 -c "import time; print(f'{time.time() - $t0:.1f}')")
  python3 -m mjx_flipper.export --checkpoint "$run" --out "$out/tables/pop${k}_s${seed}.npz" >/dev/null
  last="" deployed=0
  if [ -f "$run/validation.csv" ]; then
    last=$(tail -n "$k" "$run/validation.csv" | awk -F, '{printf "%s ", $3} END {print ""}')
    deployed=$(tail -n 1 "$run/validation.csv" | cut -d, -f5)
    cp "$run/validation.csv" "$out/tables/pop${k}_s${seed}.validation.csv"
  fi
  echo "$seed,$k,$envs,$episodes,$wall,$deployed,$last" | tee -a "$out/runs.csv"
done
echo "wrote $out/runs.csv and $out/tables/ (score them with experiments/score_tables.py)"
