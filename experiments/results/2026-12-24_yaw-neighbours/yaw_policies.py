"""Policy files driven greedily over the held-out suite from starts yawed by -1, 0 and +1 deg
(C MuJoCo, the suite's rules): does a learned controller's held-out score hold when the robot
does not face the stair exactly square? (0 deg is the suite itself.)
  python experiments/results/2026-12-24_yaw-neighbours/yaw_policies.py [--converged] POLICY.npz ... > out.csv
--converged: the constraint solve run to convergence (Newton, 50 and 50 iterations at 1e-10,
benchmarks/solver_outcomes.py's reference) instead of the robot's 10-iteration cap.
Rows go to stdout as they are measured, a progress bar with its ETA to stderr."""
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

YAWS = (-1.0, 0.0, 1.0)
CONVERGED = dict(solver_iterations=50, ls_iterations=50, solver_tolerance=1e-10)
_LOADED = {}


def run(job):
  path, row, yaw, converged = job
  robot = dataclasses.replace(world.DEFAULT_ROBOT, **CONVERGED) if converged else world.DEFAULT_ROBOT
  learned = _LOADED.setdefault(path, policy_files.load_policy(Path(path)))
  ep = rollout.episode(sim.CpuSim(heldout.stair_of(row), world.WorldConfig(robot=robot),
                                  yaw=np.deg2rad(yaw)),
                       policy.Controller(learned, seed=0))
  return (f"{Path(path).stem},{row.family},{row.direction},{row.n_steps},{row.rise:.4f},"
          f"{row.tread},{row.seed},{yaw:+.0f},{converged},{ep.success}")


if __name__ == "__main__":
  rows = heldout.stairs(10)  # The test suite: 10 stairs per cell, seed 0 (90).
  converged = "--converged" in sys.argv[1:]
  paths = [a for a in sys.argv[1:] if a != "--converged"]
  jobs = [(p, r, yaw, converged) for p in paths for yaw in YAWS for r in rows]
  print("policy,family,direction,n_steps,rise,tread,seed,yaw_deg,converged,passed", flush=True)
  with multiprocessing.get_context("spawn").Pool(2) as pool:
    for line in tqdm(pool.imap(run, jobs, chunksize=8), total=len(jobs), desc="yawed runs",
                     unit="run", file=sys.stderr):
      print(line, flush=True)
