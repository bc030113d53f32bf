"""How much faster than real time a deployed policy drives the robot in C MuJoCo on one core:
simulated seconds per wall second over whole episodes, and the share of the wall spent in the
controller (the task's decision rule and the policy), after one uncounted warm-up episode.

  python benchmarks/policy_speed.py POLICY.npz [--episodes 5] [--results benchmarks/RESULTS.md]
"""

from __future__ import annotations

import os
import time
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")  # One core's C MuJoCo and NumPy: no accelerator.

import common

from mjx_flipper.evaluation import policy, rollout
from mjx_flipper.io import errors, outdir
from mjx_flipper.physics import sim
from mjx_flipper.training import checkpoint, flags, policy_files
from terrains import catalog


class _Timed:
  """A controller that adds up the wall time spent in the policy (its decisions)."""

  def __init__(self, ctl):
    self.ctl, self.seconds = ctl, 0.0

  def __call__(self, t, meas):
    t0 = time.perf_counter()
    out = self.ctl(t, meas)
    self.seconds += time.perf_counter() - t0
    return out


def main() -> None:
  p = flags.Parser(description=__doc__.splitlines()[0])
  p.add_argument("policy", type=Path, help="a training run dir or an exported policy .npz")
  p.add_argument("--episodes", type=common.positive_int, default=5)
  p.add_argument("--env", default="multi-step", choices=("single-step", "multi-step"))
  p.add_argument("--results", type=Path, default=None)
  a = p.parse_args()
  outdir.check_appendable(a.results)
  try:
    pol = policy_files.load_policy(a.policy)
  except checkpoint.CheckpointError as e:
    p.error(str(e))
  # A first episode, not counted, compiles the decision rule (`task.jit_tick`) once.
  rollout.episode(sim.CpuSim(catalog.stair(a.env, "climb", 0)), policy.Controller(pol))
  simulated = wall = in_policy = 0.0
  for k in range(a.episodes):
    ctl = _Timed(policy.Controller(pol, seed=k))
    cs = sim.CpuSim(catalog.stair(a.env, "climb", k))
    t0 = time.perf_counter()
    ep = rollout.episode(cs, ctl)
    wall += time.perf_counter() - t0
    simulated += ep.time
    in_policy += ctl.seconds
    print(f"episode {k}: {ep.time:.1f} s simulated, success {ep.success}", flush=True)
  row = dict(policy=pol.kind, env=a.env, episodes=a.episodes, simulated_s=round(simulated, 1),
             wall_s=round(wall, 2), realtime_factor=round(simulated / wall, 1),
             policy_share=round(in_policy / wall, 3))
  print(row)
  if a.results:
    common.append_results(a.results, "Deployed policy in C MuJoCo, one core", [row])


if __name__ == "__main__":
  errors.run(main)
