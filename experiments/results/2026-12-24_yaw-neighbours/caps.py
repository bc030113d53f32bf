"""Which solver cap (or step) restores a learned controller's held-out score 1 deg off square:
each policy file given is driven greedily over the held-out suite (90 stairs) from a start
yawed +1 deg at Newton caps of 10 (the robot's), 15, 20 and 30 iterations with 5 ms steps,
and at the cap of 10 with 2.5 ms steps (C MuJoCo, the suite's rules).
  python experiments/results/2026-12-24_yaw-neighbours/caps.py POLICY.npz ... > caps.txt
One line per policy when its runs are done; a progress bar with its ETA on stderr."""
import collections
import dataclasses
import multiprocessing
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))

from mjx_flipper.core import world  # noqa: E402
from mjx_flipper.evaluation import heldout, policy, rollout  # noqa: E402
from mjx_flipper.physics import sim  # noqa: E402
from mjx_flipper.training import policy_files  # noqa: E402

SETTINGS = [(10, 0.005), (15, 0.005), (20, 0.005), (30, 0.005), (10, 0.0025)]  # (cap, step s)
_LOADED = {}


def run(job):
  path, row, cap, dt = job
  rc = dataclasses.replace(world.DEFAULT_ROBOT, solver_iterations=cap, ls_iterations=cap,
                           timestep=dt)
  learned = _LOADED.setdefault(path, policy_files.load_policy(Path(path)))
  ep = rollout.episode(sim.CpuSim(heldout.stair_of(row), world.WorldConfig(robot=rc),
                                  yaw=np.deg2rad(1.0)), policy.Controller(learned, seed=0))
  return path, cap, dt, ep.success


if __name__ == "__main__":
  rows = heldout.stairs(10)  # The test suite: 10 stairs per cell, seed 0 (90).
  for path in sys.argv[1:]:
    jobs = [(path, r, cap, dt) for cap, dt in SETTINGS for r in rows]
    passed = collections.Counter()
    with multiprocessing.get_context("spawn").Pool(2) as pool:
      for _, cap, dt, ok in tqdm(pool.imap(run, jobs, chunksize=8), total=len(jobs),
                                 desc=Path(path).stem, unit="run", file=sys.stderr):
        passed[(cap, dt)] += ok
    print(Path(path).stem, " ".join(f"cap {cap}, {dt * 1000:g} ms: {passed[(cap, dt)] / len(rows):.3f};"
                                    for cap, dt in SETTINGS), flush=True)
