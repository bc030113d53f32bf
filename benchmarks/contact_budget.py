"""How many contacts and constraint rows one world holds: the figures that size MJX-Warp's
buffers (`mjx_worlds.NACON_PER_WORLD`, `NJMAX`; the GPU cold start).

  python benchmarks/contact_budget.py --per-cell 2 --results benchmarks/RESULTS.md

C MuJoCo (the same model and collision pairs as MJX) steps the robot over held-out terrains of
every family (`--families`; default the suite's and gaps, ramps, rubble, blocks) with flippers held at
each of `--poses` for a whole episode, and records after every physics step the contacts
(`ncon`) and constraint rows (`nefc`: 4 per contact of the pyramidal cone, plus joint limits).
Warp drops contacts past its pool and rows past `njmax` without a word (the warnings are off
for speed), so the caps must exceed the worst world, not the mean one.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import common  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from mjx_flipper.core import robot, robot_v4, task, world
from mjx_flipper.evaluation import heldout  # noqa: E402
from mjx_flipper.io import errors, outdir
from mjx_flipper.physics import mjx_worlds, sim
from mjx_flipper.training import flags  # noqa: E402
from terrains import families  # noqa: E402

POSES = ("40/40", "0/0", "-40/-40", "40/-40", "-40/40", "45/45")


ROBOTS = {"v3": robot.RobotConfig, "v4": robot_v4.RobotConfigV4}  # Physics versions.


def one(job) -> dict:
  """Max and mean contacts / rows of one (row, pose, robot) episode, every physics step."""
  row, pose, robot_name = job
  front, rear = (float(x) for x in pose.split("/"))
  cfg = task.EnvConfig()
  cs = sim.CpuSim(heldout.stair_of(row), world.WorldConfig(robot=ROBOTS[robot_name]()))
  cs.apply(sim.fixed(front, rear, cfg.speed)(0.0, None))
  ncon, nefc = [], []
  for _ in range(int(round(cfg.episode_time / cs.model.opt.timestep))):
    mujoco.mj_step(cs.model, cs.data)
    ncon.append(cs.data.ncon)
    nefc.append(cs.data.nefc)
    if cs.reached_goal(cs.measurement()) or not sim.healthy(cs.data):
      break
  return dict(family=row.family, direction=row.direction, rise=row.rise, pose=pose,
              max_ncon=max(ncon), mean_ncon=float(np.mean(ncon)), max_nefc=max(nefc))


def main() -> None:
  p = flags.Parser()
  p.add_argument("--per-cell", type=common.positive_int, default=2,
                 help="held-out terrains per (family, direction) cell")
  p.add_argument("--families", nargs="+", choices=families.names(),
                 default=[*heldout.SUITE_FAMILIES, "gaps", "ramps", "rubble", "blocks"])
  p.add_argument("--poses", nargs="+", default=list(POSES))
  p.add_argument("--robot", choices=sorted(ROBOTS), default="v4", help="physics version")
  p.add_argument("--results", type=Path, default=None, help="append a table to this .md")
  a = p.parse_args()
  outdir.check_appendable(a.results)
  rows = heldout.stairs(a.per_cell, seed=0, names=tuple(a.families))
  with heldout.pool() as workers:  # Spawned, and knowing the plug-ins' families.
    runs = workers.map(one, [(r, pose, a.robot) for r in rows for pose in a.poses])
  table = []
  for fam in a.families:
    mine = [r for r in runs if r["family"] == fam]
    worst = max(mine, key=lambda r: r["max_ncon"])
    table.append(dict(family=fam, episodes=len(mine), max_contacts=worst["max_ncon"],
                      worst_at=f"{worst['direction']} {worst['rise']:.2f} m, {worst['pose']}",
                      mean_contacts=round(float(np.mean([r["mean_ncon"] for r in mine])), 1),
                      max_rows=max(r["max_nefc"] for r in mine)))
  table.append(dict(family="all", episodes=len(runs),
                    max_contacts=max(r["max_ncon"] for r in runs), worst_at="",
                    mean_contacts=round(float(np.mean([r["mean_ncon"] for r in runs])), 1),
                    max_rows=max(r["max_nefc"] for r in runs)))
  print(f"caps: NACON_PER_WORLD {mjx_worlds.NACON_PER_WORLD}, NJMAX {mjx_worlds.NJMAX}")
  for r in table:
    print(r)
  if a.results:
    common.append_results(a.results, f"Contacts and constraint rows per world (C MuJoCo, "
                          f"every physics step; {a.per_cell} per cell x {len(a.poses)} poses; "
                          f"robot {a.robot})",
                          table)


if __name__ == "__main__":
  errors.run(main)
