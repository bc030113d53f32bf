"""Whether a cheaper constraint solve changes what the robot does: the outcomes (success, stall,
tip) of 40 (stair, pose) pairs in C MuJoCo under other Newton caps, against a converged solve.

  python benchmarks/solver_outcomes.py --caps 10 6 5 4 [--results benchmarks/RESULTS.md]
  python benchmarks/solver_outcomes.py --solver cg --caps 10 20 50   # CG instead of Newton
  python benchmarks/solver_outcomes.py --caps 10 --tolerance 1e-6 1e-5   # looser stops
  python benchmarks/solver_outcomes.py --caps 10 --jacobian sparse   # the rows stored sparse

A cap N runs N solver and N line-search iterations at the robot's tolerance (or at each
`--tolerance`: the solve stops when its cost improves by less; `--solver cg`: with MuJoCo's
conjugate-gradient solver, cheaper per iteration on a GPU, no Hessian to factor); "converged"
is Newton at 50 and 50 and 1e-10. On a GPU a batch's step waits for its slowest world's solve
(`profile_step.py --solver-iterations`), so a smaller cap is the lever on the solve's share;
it is admissible only where its outcomes, and its neighbours', are the converged ones.
tests/physics/test_robot.py checks the robot's own cap on these pairs.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import common
import mujoco
import numpy as np

from mjx_flipper.core import reward, robot, world
from mjx_flipper.io import errors, outdir
from mjx_flipper.physics import sim
from mjx_flipper.training import flags  # noqa: E402
from terrains import stairs

POSES = ((45, 45), (40, 0), (20, -20), (0, 0))
CONVERGED = {"solver_iterations": 50, "ls_iterations": 50, "solver_tolerance": 1e-10}


def forty_pairs() -> list[tuple[stairs.Stair, tuple[int, int]]]:
  """24 single steps 0.10-0.45 m at 4 fixed poses, 16 five-step stairs climbed and descended
  at 45/45 and 40/0: (stair, (front, rear) deg)."""
  rng = np.random.default_rng(0)
  pairs = [(stairs.stairs(1, float(rng.uniform(0.1, 0.45)), 0.3), p) for _ in range(6)
           for p in POSES]
  for _ in range(4):
    rise, tread = float(rng.uniform(0.12, 0.2)), float(rng.uniform(0.25, 0.32))
    pairs += [(stairs.stairs(5, rise, tread, d), p) for d in ("climb", "descend")
              for p in POSES[:2]]
  return pairs


SOLVERS = {"newton": mujoco.mjtSolver.mjSOL_NEWTON, "cg": mujoco.mjtSolver.mjSOL_CG}
# How the constraint Jacobian and the mass matrix are stored: the same rows either way, so the
# same solve up to rounding ("auto", the robot's: dense below 60 dofs in C, 33 in MuJoCo Warp).
JACOBIANS = {"auto": mujoco.mjtJacobian.mjJAC_AUTO, "dense": mujoco.mjtJacobian.mjJAC_DENSE,
             "sparse": mujoco.mjtJacobian.mjJAC_SPARSE}


def outcome(stair: stairs.Stair, pose: tuple[int, int], rc: robot.RobotConfig,
            solver: str = "newton", jacobian: str = "auto") -> str:
  """'success', 'stall' or 'tip' of one 40 s run at a fixed pose (the task's tip rule at any
  tick) with `solver` (a key of SOLVERS) and `jacobian` (of JACOBIANS)."""
  cs = sim.CpuSim(stair, world.WorldConfig(robot=rc, n_boxes=stair.n_boxes))
  # Options of the solve only: C reads them every step (mj_isSparse for the Jacobian).
  cs.model.opt.solver = SOLVERS[solver]
  cs.model.opt.jacobian = JACOBIANS[jacobian]
  trace = cs.run(sim.fixed(*pose), 40.0, stop=cs.reached_goal)
  if np.any(reward.tipped(reward.RewardConfig(), trace.roll, trace.pitch)):
    return "tip"
  return "success" if cs.reached_goal(cs.measurement()) else "stall"


def main() -> None:
  p = flags.Parser()
  p.add_argument("--caps", type=common.positive_int, nargs="+", default=[10, 6, 5, 4])
  p.add_argument("--solver", choices=sorted(SOLVERS), default="newton",
                 help="the solver the caps are run with (the reference is Newton, converged)")
  p.add_argument("--tolerance", type=common.positive_float, nargs="+", default=[None],
                 help="the solver tolerances tried at each cap (default the robot's)")
  p.add_argument("--jacobian", choices=list(JACOBIANS), default="auto",
                 help="how the caps' solves store the constraint Jacobian (the reference: "
                 "the robot's, auto)")
  p.add_argument("--results", type=Path, default=None, help="append a table to this .md")
  a = p.parse_args()
  outdir.check_appendable(a.results)
  pairs = forty_pairs()
  own = world.DEFAULT_ROBOT
  ref = [outcome(s, pose, dataclasses.replace(own, **CONVERGED)) for s, pose in pairs]
  rows = []
  for cap, tol in ((c, t) for c in a.caps for t in a.tolerance):
    rc = dataclasses.replace(own, solver_iterations=cap, ls_iterations=cap,
                             solver_tolerance=tol or own.solver_tolerance)
    got = [outcome(s, pose, rc, a.solver, a.jacobian) for s, pose in pairs]
    rows.append({"solver": a.solver, "jacobian": a.jacobian, "cap": f"{cap}/{cap}",
                 "tolerance": rc.solver_tolerance,
                 "agree_with_converged": sum(map(str.__eq__, got, ref)), "pairs": len(pairs),
                 **{k: got.count(k) for k in ("success", "stall", "tip")}})
    print(rows[-1], flush=True)
  if a.results:
    common.append_results(a.results, "solver caps against a converged solve (C MuJoCo, 40 "
                          "stair-pose pairs)", rows)


if __name__ == "__main__":
  errors.run(main)
