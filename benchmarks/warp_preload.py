"""MuJoCo Warp's kernel build from an empty cache, lazily (module by module as the first step
needs them) or preloaded on all host cores (`mjx_worlds.preload_warp_kernels`: the modules a
tick needs, `preload`, or all of them, `preload_all`): seconds from launch to the first
MJX-Warp step, each in a fresh process with its own empty cache.

  python benchmarks/warp_preload.py --device cpu --results benchmarks/RESULTS.md
  python3 benchmarks/warp_preload.py --device cuda      # on a GPU, after the warp stage

A training run's whole cold start (JAX's compile too) is `benchmarks/gpu_cold_preload.sh`.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import common
from mjx_flipper import cli, outdir  # noqa: E402

STEP = """
import sys, time
t0 = time.perf_counter()
import jax, jax.numpy as jnp, warp
from mjx_flipper import cache, mjx_worlds, randomize, spec, task
cache.enable_warp_cache()
warp.config.log_level = warp.LOG_INFO
if sys.argv[1] != "lazy":
  mjx_worlds.preload_warp_kernels(sys.argv[2], None if sys.argv[1] == "preload_all" else
                                  mjx_worlds.STEP_MODULES)
  print(f"PRELOAD_S {time.perf_counter() - t0:.2f}", flush=True)
cfg = task.EnvConfig(state=spec.TINY)
worlds = mjx_worlds.Worlds(cfg, int(sys.argv[3]), impl="warp")
warp.config.log_level = warp.LOG_INFO
n = worlds.n
stair = randomize.sample_stairs(cfg, jax.random.PRNGKey(0), n, jnp.zeros((), int))
geom_pos, ctrl = worlds.geom_pos(stair), worlds.flipper_ctrl(jnp.zeros(n), jnp.zeros(n))
jax.block_until_ready(jax.jit(lambda d: worlds.step(geom_pos, d, ctrl))(
    worlds.fresh_data(stair)).qpos)
print(f"FIRST_STEP_S {time.perf_counter() - t0:.2f}", flush=True)
"""


def one(mode: str, device: str, worlds: int) -> dict:
  with tempfile.TemporaryDirectory() as cache_dir:
    env = {**os.environ, "MJX_FLIPPER_CACHE": cache_dir, "MJX_FLIPPER_WARP_PRELOAD": "0"}
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-c", STEP, mode, device, str(worlds)],
                         capture_output=True, text=True, env=env, timeout=1200,
                         cwd=Path(__file__).resolve().parents[1])
    wall = time.perf_counter() - t0
  if res.returncode != 0:
    raise SystemExit(f"error: the {mode} run failed: {res.stderr.strip().splitlines()[-1:]}")
  log = res.stdout + res.stderr
  value = lambda key: next((float(x.split()[1]) for x in log.splitlines()
                            if x.startswith(key)), None)
  built = [x for x in log.splitlines() if "(compiled)" in x and " took " in x]
  return {"mode": mode, "device": device, "worlds": worlds, "modules_built": len(built),
          "preload_s": value("PRELOAD_S") or "", "first_step_s": value("FIRST_STEP_S"),
          "process_wall_s": round(wall, 1)}


def main() -> None:
  p = cli.Parser()
  p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
  p.add_argument("--worlds", type=common.positive_int, default=2)
  p.add_argument("--modes", nargs="+", choices=("lazy", "preload", "preload_all"),
                 default=["lazy", "preload", "preload_all"], help="rows, in this order")
  p.add_argument("--results", type=Path, default=None, help="append a table to this .md")
  a = p.parse_args()
  outdir.check_appendable_or_exit(a.results)
  rows = []
  for mode in a.modes:
    rows.append(one(mode, a.device, a.worlds))
    print(rows[-1], flush=True)
  if a.results:
    common.append_results(a.results, f"Warp kernel build from an empty cache, lazy vs "
                          f"preloaded ({a.device}, {a.worlds} worlds)", rows)


if __name__ == "__main__":
  main()
