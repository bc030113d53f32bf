"""Which part of eval's perturbed start (+-5 cm along the stair, +-2 deg of yaw) defeats the
policies' LiDAR climb: each policy file given climbs from starts moved -4..+4 cm, each at a
yaw of -2, 0 and +2 deg (C MuJoCo, the training episode's rules, greedy).
  python experiments/results/2026-12-24_lidar-poses/perturbations.py POLICY.npz ... > out.csv
Rows go to stdout as they are measured, a progress bar with its ETA to stderr."""
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))

from mjx_flipper.core import task  # noqa: E402
from mjx_flipper.evaluation import paper, policy, rollout  # noqa: E402
from mjx_flipper.physics import sim  # noqa: E402
from mjx_flipper.training import policy_files  # noqa: E402

CFG = task.EnvConfig()
LIDAR = paper.lidar_stair("climb")
jobs = [(p, dx, yaw) for p in sys.argv[1:] for dx in (-0.04, -0.02, 0.0, 0.02, 0.04)
        for yaw in (-2.0, 0.0, 2.0)]
print("policy,x_offset_m,yaw_deg,success,tipped,time_s", flush=True)
loaded = {}
for p, dx, yaw in tqdm(jobs, desc="climbs", unit="climb", file=sys.stderr):
  learned = loaded.setdefault(p, policy_files.load_policy(Path(p)))
  cs = sim.CpuSim(LIDAR, x_offset=dx, yaw=np.deg2rad(yaw))
  ep = rollout.episode(cs, policy.Controller(learned, CFG, greedy=True, seed=0), CFG)
  print(f"{Path(p).stem},{dx:.2f},{yaw:.0f},{ep.success},{ep.tipped},{ep.time:.1f}", flush=True)
