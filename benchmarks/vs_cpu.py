"""MJX on the accelerator vs MuJoCo C on all host cores, same model and stairs, one run.

  python benchmarks/vs_cpu.py --mjx-envs 16384 --cpu-envs 256 --results benchmarks/RESULTS.md
"""

from __future__ import annotations

import os
from pathlib import Path

import common
import throughput

from mjx_flipper.core import spec
from mjx_flipper.io import errors, outdir
from mjx_flipper.training import flags  # noqa: E402


def main() -> None:
  p = flags.Parser()
  p.add_argument("--mjx-envs", type=common.positive_int, default=4096)
  p.add_argument("--cpu-envs", type=common.positive_int, default=256)
  p.add_argument("--ticks", type=common.positive_int, default=50)
  p.add_argument("--state-spec", default="paper", choices=tuple(spec.PRESETS))
  p.add_argument("--physics-impl", choices=flags.PHYSICS_IMPLS, default="auto")
  p.add_argument("--results", type=Path, default=None)
  a = p.parse_args()
  outdir.check_appendable(a.results)
  mjx = throughput.full_tick("mjx", a.mjx_envs, a.ticks, a.state_spec, impl=a.physics_impl)
  cpu = throughput.full_tick("cpu", a.cpu_envs, max(5, a.ticks // 5), a.state_spec,
                             os.cpu_count())
  ratio = mjx["env_steps_per_s"] / cpu["env_steps_per_s"]
  row = dict(impl=mjx["impl"], mjx_envs=a.mjx_envs, mjx_env_steps_per_s=mjx["env_steps_per_s"],
             cpu_envs=a.cpu_envs, cpu_threads=os.cpu_count(),
             cpu_env_steps_per_s=cpu["env_steps_per_s"], ratio_mjx_over_c=round(ratio, 2))
  print(row)
  if a.results:
    common.append_results(a.results, "MJX vs MuJoCo C, same invocation", [row])


if __name__ == "__main__":
  errors.run(main)
