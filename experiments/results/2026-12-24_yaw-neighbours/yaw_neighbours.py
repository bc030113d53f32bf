"""Every pass of a fixed pose on the held-out suite, run again from a start yawed by -1 and +1
deg (C MuJoCo, the suite's rules): which of the suite's outcomes hold when the robot does not
face the stair exactly square?
  python experiments/results/2026-12-24_yaw-neighbours/yaw_neighbours.py [--converged] BASELINES_CSV > out.csv
--converged: the constraint solve run to convergence (Newton, 50 and 50 iterations at 1e-10)
instead of the robot's 10-iteration cap.
BASELINES_CSV: a held-out report's `heldout_baselines.csv` (every pose on every suite stair).
Rows go to stdout as they are measured, a progress bar with its ETA to stderr."""
import csv
import dataclasses
import multiprocessing
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))

from mjx_flipper.core import world  # noqa: E402
from mjx_flipper.evaluation import heldout, rollout  # noqa: E402
from mjx_flipper.physics import sim  # noqa: E402

YAWS = (-1.0, 1.0)
CONVERGED = dict(solver_iterations=50, ls_iterations=50, solver_tolerance=1e-10)


def run(job):
  r, pose, yaw, converged = job
  robot = dataclasses.replace(world.DEFAULT_ROBOT, **CONVERGED) if converged else world.DEFAULT_ROBOT
  stair = heldout.stair_of(heldout.Row(r["family"], r["direction"], int(r["n_steps"]),
                                       float(r["rise"]), float(r["tread"]), int(r["seed"])))
  front, rear = (float(x) for x in pose.split("/"))
  ep = rollout.episode(sim.CpuSim(stair, world.WorldConfig(robot=robot), yaw=np.deg2rad(yaw)), sim.fixed(front, rear))
  return (f"{r['family']},{r['direction']},{r['n_steps']},{float(r['rise']):.4f},{r['tread']},"
          f"{r['seed']},{pose},{yaw:+.0f},{converged},{ep.success}")


if __name__ == "__main__":
  converged = "--converged" in sys.argv[1:]
  rows = list(csv.DictReader(open([a for a in sys.argv[1:] if a != "--converged"][0])))
  poses = [k for k in rows[0] if "/" in k and ":" not in k]
  jobs = [(r, p, yaw) for r in rows for p in poses if r[p] == "True" for yaw in YAWS]
  jobs = [(*j, converged) for j in jobs]
  print("family,direction,n_steps,rise,tread,seed,pose,yaw_deg,converged,passed", flush=True)
  with multiprocessing.get_context("spawn").Pool(2) as pool:
    for line in tqdm(pool.imap(run, jobs, chunksize=4), total=len(jobs), desc="yawed passes",
                     unit="run", file=sys.stderr):
      print(line, flush=True)
