"""Success of fixed flipper poses on the training distribution (C MuJoCo).

  python benchmarks/fixed_baseline.py --stairs 40              # the fixed 45 deg baseline
  python benchmarks/fixed_baseline.py --stairs 20 --any-pose   # ceiling: best of the 25 poses
  python benchmarks/fixed_baseline.py --every-pose --terrains single-step multi-step lidar

Same stairs as training (rise U(0, 0.3) m, tread U(0.15, 0.2) m, 5 steps), same success and
tip-over rules as `task.tick` (goal 0.7 m past the last edge, |roll| > 45, |pitch| > 68 deg,
40 s limit). The 45 deg baseline is the yardstick a learned table must beat. `--any-pose`
counts a stair as passable when at least one of the 25 fixed (front, rear) poses of the action
set passes it: an estimate of the share of held-out stairs a table can reach (a table switches
poses on the way, so it is an estimate, not a bound).
"""

from __future__ import annotations

import itertools
import multiprocessing
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import common  # noqa: E402
from mjx_flipper import cli  # noqa: E402
import numpy as np

from mjx_flipper import heldout, sim, spec, task
from terrains import catalog, stairs

POSES = list(itertools.product(spec.FLIPPER_ANGLES, spec.FLIPPER_ANGLES))


def passes(stair: stairs.Stair, front: float, rear: float) -> bool:
  return heldout.passes(stair, sim.fixed(front, rear, task.EnvConfig().speed))


def any_pose(stair: stairs.Stair) -> bool:
  return any(passes(stair, f, r) for f, r in POSES)


def run(n: int, seed: int, front: float, rear: float, any_of_poses: bool) -> dict:
  rng = np.random.default_rng(seed)
  jobs = [(d, stairs.random_stairs(rng, d)) for d in stairs.DIRECTIONS for _ in range(n)]
  with multiprocessing.get_context("spawn").Pool() as pool:  # A fork can hang JAX threads.
    if any_of_poses:
      ok = pool.map(any_pose, [s for _, s in jobs])
    else:
      ok = pool.starmap(passes, [(s, front, rear) for _, s in jobs])
  return {d: float(np.mean([o for (dd, _), o in zip(jobs, ok) if dd == d]))
          for d in stairs.DIRECTIONS}


def _pose_on(front: float, rear: float, stair: stairs.Stair) -> bool:
  return passes(stair, front, rear)


def pose_matrix(stair_list) -> np.ndarray:
  """(25, n) bool: whether each of the 25 poses passes each stair (all cores)."""
  with multiprocessing.get_context("spawn").Pool() as pool:  # A fork can hang JAX threads.
    ok = pool.starmap(_pose_on, [(f, r, s) for f, r in POSES for s in stair_list])
  return np.array(ok, bool).reshape(len(POSES), len(stair_list))


def poses_on_terrains(names) -> dict:
  """{"<terrain> <direction>": [poses that pass]} for each named terrain, both directions:
  which fixed poses solve the paper's evaluation stairs without learning."""
  cells = [(n, d) for n in names for d in catalog.directions(n)]
  passed = pose_matrix([catalog.stair(n, d) for n, d in cells])
  return {f"{n} {d}": [f"{f:g}/{r:g}" for (f, r), ok in zip(POSES, passed[:, i]) if ok]
          for i, (n, d) in enumerate(cells)}


if __name__ == "__main__":
  p = cli.Parser()
  p.add_argument("--stairs", type=common.positive_int, default=40, help="stairs per direction")
  p.add_argument("--seed", type=common.seed, default=0)
  p.add_argument("--front", type=cli.flipper_angle, default=45.0)
  p.add_argument("--rear", type=cli.flipper_angle, default=45.0)
  p.add_argument("--any-pose", action="store_true",
                 help="a stair passes when any of the 25 fixed poses passes it")
  p.add_argument("--every-pose", action="store_true",
                 help="each of the 25 poses on the --terrains (the held-out suite runs every "
                 "pose itself: python -m mjx_flipper.eval --envs heldout)")
  p.add_argument("--terrains", nargs="+", choices=catalog.names(), default=None,
                 help="with --every-pose: each pose on these named terrains, both directions")
  a = p.parse_args()
  if a.every_pose != bool(a.terrains):
    p.error("--every-pose and --terrains go together")
  if a.every_pose:
    for cell, ok in poses_on_terrains(a.terrains).items():
      print(f"{cell}: {len(ok)} of {len(POSES)} poses pass: {' '.join(ok)}")
    sys.exit(0)
  pose = "any of the 25" if a.any_pose else {"front": a.front, "rear": a.rear}
  print({"pose": pose, "stairs_per_direction": a.stairs,
         **run(a.stairs, a.seed, a.front, a.rear, a.any_pose)})
