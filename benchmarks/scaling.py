"""Throughput vs device count with a fixed per-device batch (weak scaling), one process.

  python benchmarks/scaling.py --per-device 8192 --devices 1 2 --results benchmarks/RESULTS.md

For each device count k: k * per-device worlds sharded over k devices; prints env-steps/s,
scaling efficiency against k = 1, and whether the Q-table replicas are bit-identical.
"""

from __future__ import annotations

import time
from pathlib import Path

import common
import jax
import numpy as np

from mjx_flipper.core import spec, task
from mjx_flipper.io import errors, outdir
from mjx_flipper.training import (
  flags,  # noqa: E402
  mjx_backend,
)


def main() -> None:
  p = flags.Parser()
  p.add_argument("--per-device", type=common.positive_int, default=8192)
  p.add_argument("--devices", type=common.positive_int, nargs="+", default=[1, len(jax.devices())])
  p.add_argument("--ticks", type=common.positive_int, default=20)
  p.add_argument("--state-spec", default="paper", choices=tuple(spec.PRESETS))
  p.add_argument("--results", type=Path, default=None)
  a = p.parse_args()
  outdir.check_appendable(a.results)
  if max(a.devices) > len(jax.devices()):
    p.error(f"--devices {max(a.devices)}: JAX sees only {len(jax.devices())} devices")
  rows, base = [], None
  for k in a.devices:
    cfg = task.EnvConfig(state=spec.PRESETS[a.state_spec], schedule="mixed")
    backend = mjx_backend.MjxBackend(cfg, a.per_device * k, devices=k)
    carry = backend.init(jax.random.PRNGKey(0))
    carry, _ = backend.run(carry, a.ticks)  # Compile (the carry is donated: chain it).
    jax.block_until_ready(carry.train)
    t0 = time.perf_counter()
    carry, _ = backend.run(carry, a.ticks)
    jax.block_until_ready(carry.train)
    steady = time.perf_counter() - t0
    steps = a.per_device * k * a.ticks * cfg.substeps / steady
    table = backend.agent.table(carry.train.agent)
    shards = [np.asarray(s.data) for s in table.addressable_shards]
    base = base or steps
    row = dict(devices=k, num_envs=a.per_device * k, env_steps_per_s=round(steps),
               speedup=round(steps / base, 2), efficiency_pct=round(100 * steps / base / k, 1),
               replicas_equal=all(np.array_equal(shards[0], x) for x in shards))
    print(row, flush=True)
    rows.append(row)
  if a.results:
    common.append_results(a.results, "weak scaling over devices", rows)


if __name__ == "__main__":
  errors.run(main)
