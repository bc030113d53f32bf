"""Capability map: every fixed pose of the 5 x 5 action set, 45/45 and the scripted climbing
sequence against single steps 0.05-0.50 m and 0.6 / 1.0 m walls, in C MuJoCo on all cores.

  python benchmarks/capability_map.py --out benchmarks/out/capability --results benchmarks/RESULTS.md

Writes to --out: capability.csv (a row per run: pose, rise, outcome, highest base z),
capability.md (S success / - stall / T tip per pose and rise, the highest step each climbs
with every lower one climbed too) and capability.png (the heat map). `--offsets` repeats each
run with the start moved +-5 cm and yawed +-3 deg: an outcome that flips there is noise.
"""

from __future__ import annotations

import csv
import datetime
import os
import sys
from multiprocessing import get_context
from pathlib import Path

import common  # noqa: F401  Puts the project on sys.path.

from mjx_flipper.evaluation import capability  # noqa: E402
from mjx_flipper.io import errors, outdir
from mjx_flipper.training import flags

SYMBOL = {"success": "S", "stall": "-", "tip": "T"}
OFFSETS = ((0.0, 0.0), (0.05, 0.0), (-0.05, 0.0), (0.0, 3.0), (0.0, -3.0))


def run_map(poses, rises, offsets=((0.0, 0.0),), processes=None, friction=None) -> list[dict]:
  mu = capability.world.DEFAULT_ROBOT.friction if friction is None else friction
  jobs = [(p, r, dx, yaw, mu) for p in poses for r in rises for dx, yaw in offsets]
  # Spawned, not forked: the parent may hold JAX threads. mj_step needs no JAX in the workers.
  with get_context("spawn").Pool(processes or os.cpu_count()) as pool:
    return list(pool.imap(capability.pose_run, jobs, chunksize=4))


def markdown(rows: list[dict], rises) -> str:
  poses = list(dict.fromkeys(r["pose"] for r in rows))
  best = capability.highest_climbed([r for r in rows if r["x_offset"] == 0 and r["yaw_deg"] == 0])
  head = "| pose | " + " | ".join(f"{r:g}" for r in rises) + " | highest climbed |"
  lines = [head, "|" + "---|" * (len(rises) + 2)]
  for p in poses:
    cells = []
    for rise in rises:
      outs = {r["outcome"] for r in rows if r["pose"] == p and r["rise"] == rise}
      base = next(r["outcome"] for r in rows if r["pose"] == p and r["rise"] == rise
                  and r["x_offset"] == 0 and r["yaw_deg"] == 0)
      cells.append(SYMBOL[base] + ("*" if len(outs) > 1 else ""))
    lines.append(f"| {p} | " + " | ".join(cells) + f" | {best[p]:g} |")
  return "\n".join(lines) + "\n"


def heat_map(rows: list[dict], rises, path: Path) -> None:
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  import numpy as np
  poses = list(dict.fromkeys(r["pose"] for r in rows))
  code = {"success": 2, "stall": 1, "tip": 0}
  grid = np.array([[code[next(r["outcome"] for r in rows if r["pose"] == p and r["rise"] == h
                                and r["x_offset"] == 0 and r["yaw_deg"] == 0)]
                    for h in rises] for p in poses])
  fig, ax = plt.subplots(figsize=(1.0 + 0.55 * len(rises), 0.28 * len(poses) + 1.2))
  cmap = matplotlib.colors.ListedColormap(["#c0392b", "#bdc3c7", "#27ae60"])
  ax.imshow(grid, cmap=cmap, vmin=0, vmax=2, aspect="auto")
  ax.set_xticks(range(len(rises)), [f"{h:g}" for h in rises])
  ax.set_yticks(range(len(poses)), poses, fontsize=7)
  ax.set(xlabel="single step rise (m); 0.6 and 1.0 are walls",
         title="success (green) / stall (grey) / tip (red)")
  fig.tight_layout()
  fig.savefig(path, dpi=110)
  plt.close(fig)


def main(argv=None) -> int:
  p = flags.Parser(prog="capability_map.py", description=__doc__.splitlines()[0])
  p.add_argument("--out", type=flags.out_path, default=Path("benchmarks/out/capability"))
  p.add_argument("--results", type=Path, default=None, help="append the map to this .md")
  p.add_argument("--offsets", action="store_true", help="also start +-5 cm and yawed +-3 deg")
  p.add_argument("--processes", type=flags.positive_int, default=None)
  p.add_argument("--friction", type=flags.physical(type(capability.world.DEFAULT_ROBOT),
                                                   "friction"), default=None, metavar="MU",
                 help="belt-terrain friction for a sensitivity map (default the robot's)")
  p.add_argument("--poses", nargs="+", default=None, metavar="FRONT/REAR",
                 help="a subset (e.g. 0/0 40/-40 front-up/rear-push/flatten); default all")
  a = p.parse_args(argv)
  names = [capability.pose_name(f, r) for f, r in capability.POSES] + list(capability.SEQUENCES)
  poses = a.poses or names
  unknown = [x for x in poses if x not in names]
  if unknown:
    p.error(f"unknown pose {unknown[0]!r}; use FRONT/REAR of the action set, 45/45 or "
            f"{', '.join(capability.SEQUENCES)}")
  outdir.check_appendable(a.results)  # Before the claim: a refusal leaves no dir.
  outdir.claim(a.out, "benchmarks/capability_map")
  rises = capability.RISES
  rows = run_map(poses, rises, OFFSETS if a.offsets else ((0.0, 0.0),), a.processes, a.friction)
  with (a.out / "capability.csv").open("w", newline="") as f:
    w = csv.DictWriter(f, fieldnames=list(rows[0]), lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
  table = markdown(rows, rises)
  (a.out / "capability.md").write_text(table)
  heat_map(rows, rises, a.out / "capability.png")
  print(table)
  if a.results:
    v = common.versions()
    mu = rows[0]["friction"]
    flips = ", start +-5 cm / +-3 deg yaw: * = flips" if a.offsets else ""
    common.append_results_text(a.results, f"\n## {datetime.date.today()} — capability map, "
                               f"friction {mu:g} (C MuJoCo {v['mujoco']}, {v['host_cpus']} "
                               f"host CPUs{flips})\n\n" + table)
  return 0


if __name__ == "__main__":
  errors.run(main)
