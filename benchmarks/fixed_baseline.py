"""Success rate of the fixed 45 deg flipper baseline on the training distribution (C MuJoCo).

  python benchmarks/fixed_baseline.py --stairs 40

Same stairs as training (rise U(0, 0.3) m, tread U(0.15, 0.2) m, 5 steps), same success and
tip-over rules as `learner.tick` (goal 0.7 m past the last edge, |roll| > 45, |pitch| > 68 deg,
40 s limit). The yardstick a learned table must beat.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from mjx_flipper import learner, sim  # noqa: E402
from terrains import stairs  # noqa: E402


def run(n: int, seed: int, front: float, rear: float) -> dict:
  rng = np.random.default_rng(seed)
  lim = learner.EnvConfig().reward
  out = {}
  for direction in stairs.DIRECTIONS:
    ok = 0
    for _ in range(n):
      cs = sim.CpuSim(stairs.random_stairs(rng, direction))
      stop = lambda m: (cs.reached_goal(m) or abs(m.roll) > lim.roll_limit
                        or abs(m.pitch) > lim.pitch_limit)
      cs.run(sim.fixed(front, rear), learner.EnvConfig().episode_time, stop=stop)
      m = cs.measurement()
      ok += cs.reached_goal(m) and abs(m.roll) <= lim.roll_limit and abs(m.pitch) <= lim.pitch_limit
    out[direction] = ok / n
  return out


if __name__ == "__main__":
  p = argparse.ArgumentParser()
  p.add_argument("--stairs", type=int, default=40, help="stairs per direction")
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--front", type=float, default=45.0)
  p.add_argument("--rear", type=float, default=45.0)
  a = p.parse_args()
  print({"front": a.front, "rear": a.rear, "stairs_per_direction": a.stairs,
         **run(a.stairs, a.seed, a.front, a.rear)})
