"""Training throughput (physics + sensors + discretize + Q-update) per backend and batch size.

  python benchmarks/throughput.py --backend mjx --num-envs 1024 4096 16384 --out DIR

Prints one row per size with device, versions, compile time (first chunk) and steady-state
env-steps/s and decisions/s; writes throughput.csv under --out.
"""

from __future__ import annotations

import argparse
import csv
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import mujoco  # noqa: E402

from mjx_flipper import learner, spec, train  # noqa: E402


def measure(backend_name: str, num_envs: int, ticks: int, state_spec: str, threads=None) -> dict:
  cfg = learner.EnvConfig(state=spec.PRESETS[state_spec], schedule="mixed")
  backend = train.make_backend(cfg, backend_name, num_envs, threads)
  carry = backend.init(jax.random.PRNGKey(0))
  t0 = time.perf_counter()
  carry, _ = backend.run(carry, ticks)
  jax.block_until_ready(carry.train.q)
  first = time.perf_counter() - t0
  d0 = int(carry.train.decisions)
  e0 = int(carry.train.episodes)
  t0 = time.perf_counter()
  carry, _ = backend.run(carry, ticks)
  jax.block_until_ready(carry.train.q)
  steady = time.perf_counter() - t0
  steps = num_envs * ticks * cfg.substeps
  device = (jax.devices()[0].device_kind if backend_name == "mjx"
            else f"{platform.processor() or platform.machine()} x{backend.threads} threads")
  return dict(
      backend=backend_name, device=device, num_envs=num_envs, state_spec=state_spec,
      ticks=ticks, first_chunk_s=round(first, 2), compile_s=round(max(first - steady, 0), 2),
      steady_s=round(steady, 3), env_steps_per_s=round(steps / steady),
      decisions_per_s=round((int(carry.train.decisions) - d0) / steady),
      episodes_per_s=round((int(carry.train.episodes) - e0) / steady, 2),
      jax=jax.__version__, mujoco=mujoco.__version__)


def main() -> None:
  p = argparse.ArgumentParser()
  p.add_argument("--backend", choices=("mjx", "cpu"), nargs="+", default=["mjx"])
  p.add_argument("--num-envs", type=int, nargs="+", default=[64])
  p.add_argument("--ticks", type=int, default=50, help="control ticks (20 steps each) timed")
  p.add_argument("--state-spec", default="paper")
  p.add_argument("--threads", type=int, default=None)
  p.add_argument("--out", type=Path, default=Path("benchmarks/out"))
  a = p.parse_args()
  a.out.mkdir(parents=True, exist_ok=True)
  rows = []
  for b in a.backend:
    for n in a.num_envs:
      row = measure(b, n, a.ticks, a.state_spec, a.threads)
      print(row, flush=True)
      rows.append(row)
  with (a.out / "throughput.csv").open("a", newline="") as f:
    w = csv.DictWriter(f, fieldnames=list(rows[0]))
    if f.tell() == 0:
      w.writeheader()
    w.writerows(rows)


if __name__ == "__main__":
  main()
