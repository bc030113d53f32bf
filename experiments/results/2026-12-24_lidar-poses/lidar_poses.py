"""The paper's LiDAR stair climbed by every fixed pose from eval's 3 starts, the same climb on
regular 7-step stairs of neighbouring rises, and the decisions of any policy files given
(C MuJoCo, the training episode's rules, greedy): does any fixed pose climb it, and how does a
policy that does?
  python experiments/results/2026-12-24_lidar-poses/lidar_poses.py [POLICY.npz ...] > rows.csv
Rows go to stdout as they are measured (`kind` run: one climb; `kind` decision: a policy's
flipper command at each decision of its runs), a progress bar with its ETA to stderr."""
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))

from mjx_flipper.core import task  # noqa: E402
from mjx_flipper.evaluation import paper, policy, rollout  # noqa: E402
from mjx_flipper.physics import sim  # noqa: E402
from mjx_flipper.training import policy_files  # noqa: E402
from terrains import stairs  # noqa: E402

CFG = task.EnvConfig()
ANGLES = (40, 20, 0, -20, -40)
POSES = [(f, r) for f in ANGLES for r in ANGLES]
LIDAR = paper.lidar_stair("climb")
# Regular 7-step stairs on the LiDAR stair's tread (0.25 m), rises around its 0.19 m.
NEIGHBOURS = [(f"7x{rise:.2f}/0.25", stairs.stairs(7, rise, 0.25)) for rise in (0.15, 0.17, 0.19, 0.21)]


def climb(stair, controller, start):
  """One greedy climb from eval's start `start` (k > 0: moved +-5 cm, yawed +-2 deg), with the
  commands at each control tick."""
  rng = np.random.default_rng(start)
  dx, yaw = (rng.uniform(-0.05, 0.05), rng.uniform(-2.0, 2.0)) if start else (0.0, 0.0)
  cs = sim.CpuSim(stair, x_offset=dx, yaw=np.deg2rad(yaw))
  ticks = []

  def logged(t, meas):
    cmd = controller(t, meas)
    ticks.append((t, meas.pos[0], meas.pos[2], meas.pitch, cmd.front_deg, cmd.rear_deg))
    return cmd
  ep = rollout.episode(cs, logged, CFG)
  return ep, np.array(ticks)


def row(*cols):
  print(",".join(f"{c:.3f}" if isinstance(c, float) else str(c) for c in cols), flush=True)


policies = [(Path(p).stem, policy_files.load_policy(Path(p))) for p in sys.argv[1:]]
jobs = ([("lidar", LIDAR, f"{f}/{r}", s) for f, r in POSES for s in (0, 1, 2)]
        + [(name, st, f"{f}/{r}", 0) for name, st in NEIGHBOURS for f, r in POSES]
        + [("lidar", LIDAR, name, s) for name, _ in policies for s in (0, 1, 2)])
row("kind", "stair", "controller", "start", "success", "tipped", "t", "x", "z", "pitch",
    "front", "rear")
for stair_name, stair, name, start in tqdm(jobs, desc="climbs", unit="climb", file=sys.stderr):
  learned = dict(policies).get(name)
  if learned is None:
    front, rear = (float(x) for x in name.split("/"))
    ctl = sim.fixed(front, rear, speed=CFG.speed)
  else:
    ctl = policy.Controller(learned, CFG, greedy=True, seed=start)
  ep, ticks = climb(stair, ctl, start)
  last = ticks[-1]
  row("run", stair_name, name, start, ep.success, ep.tipped, ep.time, *map(float, last[1:4]), "", "")
  if learned is not None:
    changed = [0] + [i for i in range(1, len(ticks)) if tuple(ticks[i, 4:]) != tuple(ticks[i - 1, 4:])]
    for t, x, z, pitch, f, r in ticks[changed]:
      row("decision", stair_name, name, start, "", "", float(t), float(x), float(z), float(pitch),
          int(f), int(r))
