"""Every member's table of population runs, and their mean (one process: 20 exports cost one JAX start).
  python3 experiments/results/2026-12-24_ensemble/h200/members.py RUN_ROOT OUT SEED...
(RUN_ROOT holds population_study.sh's runs, k4_sS.)"""
import sys
from pathlib import Path
import numpy as np
from mjx_flipper.evaluation import policy
from mjx_flipper.training import checkpoint, policy_files

root, out = Path(sys.argv[1]), Path(sys.argv[2])
out.mkdir(parents=True, exist_ok=True)
for s in sys.argv[3:]:
  run = next(root.glob(f"k*_s{s}"), None)
  if run is None or not (run / "checkpoints").is_dir():
    continue
  cfg = checkpoint.read_config(checkpoint.run_dir_of(run))
  robot, k = cfg["env"]["world"]["robot"], int(cfg.get("population", 1))
  qs = []
  for m in range(k):
    pol = policy_files.load_policy(run, m)
    qs.append(np.asarray(pol.q))
    policy.save(policy.Table(policy.SparseTable.of(qs[-1]), pol.state_spec), out / f"s{s}_m{m}.npz", robot, str(run))
  policy.save(policy.Table(policy.SparseTable.of(np.mean(qs, 0)), pol.state_spec), out / f"s{s}_mean.npz", robot, str(run))
  print(s, "members", k, "visited", [int(np.any(q != 0, 1).sum()) for q in qs], flush=True)
