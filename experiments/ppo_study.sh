#!/usr/bin/env bash
# PPO on the deploy command's worlds, on one GPU: `train --algorithm ppo` over seeds, each
# run's policy exported with its learning curve; score them after with experiments/score_tables.py.
#   [BACKEND=cpu] [EXTRA_FLAGS="--horizon 4"] bash experiments/ppo_study.sh OUT NUM_ENVS EPISODES SEED...
# Needs mujoco, mujoco-mjx and warp-lang importable (the GPU machine: ../shared/gpu/README.md);
# BACKEND=cpu trains on the C backend instead (MuJoCo C on every core).
# Each run shows its progress bar (with an ETA) on stderr and its summary on stdout.
set -uo pipefail
out=$1 envs=$2 episodes=$3; shift 3
source benchmarks/gpu_lib.sh
new_or_empty_out "$out" || exit 2
mkdir -p "$out/tables"
echo "seed,num_envs,episodes,wall_s,env_steps_s,decisions_s" > "$out/runs.csv"
for seed in "$@"; do
  run=$(mktemp -d /tmp/ppo_run.XXXXXX)
  t0=$(date +%s.%N)
  backend="--backend mjx --physics-impl warp"
  [ "${BACKEND:-mjx}" = cpu ] && backend="--backend cpu"
  log=$(python3 -m mjx_flipper.train $backend --terrain mix \
    --state-spec tuned --schedule mixed --algorithm ppo --num-envs "$envs" --episodes "$episodes" \
    --seed "$seed" --heldout-every 0 ${EXTRA_FLAGS:-} --out "$run" | quiet)
  wall=$(python3 -c "import time; print(f'{time.time() - $t0:.1f}')")
  echo "$log" | grep -v "^$" | tail -2
  python3 -m mjx_flipper.export --checkpoint "$run" --out "$out/tables/ppo_s${seed}.npz" >/dev/null
  cp "$run/episodes.csv" "$out/tables/ppo_s${seed}.episodes.csv"
  steps=$(echo "$log" | sed -n 's/.* \([0-9,]*\) env-steps\/s.*/\1/p' | tr -d ,)
  decisions=$(echo "$log" | sed -n 's/.* \([0-9,]*\) decisions\/s.*/\1/p' | tr -d ,)
  echo "$seed,$envs,$episodes,$wall,$steps,$decisions" | tee -a "$out/runs.csv"
done
echo "wrote $out/runs.csv and $out/tables/ (score them with experiments/score_tables.py)"
