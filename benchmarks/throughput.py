"""Throughput of the full training tick, and of the physics and the Q-update alone.

  python benchmarks/throughput.py --num-envs 64 1024 4096 16384 32768 --physics-impl warp jax --out DIR

Full tick = physics (20 MJX steps) + sensors + discretize + reward + Q-update + resets. Compile
time (first call minus a steady call) is printed apart from steady-state speed. Each
(impl, size) row is printed and appended to DIR/throughput.csv as soon as it is measured;
DIR/throughput.png (log-x) and the --results table come at the end. On a GPU each row has its
memory (`memory_columns`): what its worlds and carry hold at its end, and its peak where the
peak is its own (JAX keeps one peak per process, so a row below an earlier row's peak has none).
"""

from __future__ import annotations

import time
from pathlib import Path

import common  # Also puts the project on sys.path.
import jax
import jax.numpy as jnp

from mjx_flipper.agents import tabular
from mjx_flipper.core import robot, robot_v4, spec, task, world
from mjx_flipper.io import errors, outdir
from mjx_flipper.physics import mjx_worlds
from mjx_flipper.training import (
  backends,
  flags,  # noqa: E402
)


def _time(fn, *args):
  t0 = time.perf_counter()
  out = fn(*args)
  jax.block_until_ready(out)
  first = time.perf_counter() - t0
  t0 = time.perf_counter()
  out = fn(*args)
  jax.block_until_ready(out)
  return first, time.perf_counter() - t0, out


ROBOTS = {"v3": robot.RobotConfig, "v4": robot_v4.RobotConfigV4}  # Physics versions.


def full_tick(backend_name, n, ticks, st, threads=None, impl=None, graph_mode=None,
              robot_name="v4") -> dict:
  cfg = task.EnvConfig(state=spec.PRESETS[st], schedule="mixed",
                       world=world.WorldConfig(robot=ROBOTS[robot_name]()))
  backend = backends.make_backend(cfg, backend_name, n, threads, devices=1, impl=impl,
                                  graph_mode=graph_mode)
  carry = backend.init(jax.random.PRNGKey(0))
  t0 = time.perf_counter()
  carry, _ = backend.run(carry, ticks)
  jax.block_until_ready(carry.train)
  first = time.perf_counter() - t0
  d0, e0 = int(carry.train.counters.decisions), int(carry.train.counters.episodes)
  t0 = time.perf_counter()
  carry, _ = backend.run(carry, ticks)
  jax.block_until_ready(carry.train)
  steady = time.perf_counter() - t0
  steps = n * ticks * cfg.substeps
  impl = getattr(backend, "impl", "c")
  # The graph column on MJX rows only (all of a sweep's rows share one CSV header).
  graph = {"graph": (graph_mode or "default") if impl == "warp" else ""} \
      if backend_name == "mjx" else {}
  return dict(backend=backend_name, impl=impl, **graph, num_envs=n, compile_s=round(max(first - steady, 0), 1),
              env_steps_per_s=round(steps / steady),
              decisions_per_s=round((int(carry.train.counters.decisions) - d0) / steady),
              episodes_per_s=round((int(carry.train.counters.episodes) - e0) / steady, 1),
              _backend=backend, _carry=carry, _tick_s=steady / ticks)


def physics_only(backend, carry, ticks) -> float:
  """Seconds per tick of the MJX physics alone (same worlds, flippers held)."""
  worlds = backend.worlds
  ctrl = worlds.ctrl(carry.env)
  shape = worlds.step_shape(carry.env.stair)

  @jax.jit
  def run(data):
    return jax.lax.fori_loop(0, ticks, lambda _, d: worlds.step(carry.geom_pos, d, ctrl, shape),
                             data)
  _, steady, _ = _time(run, carry.data)
  return steady / ticks


def qupdate_only(cfg_spec, n, ticks) -> float:
  """Seconds per tick of TD errors + the masked, averaged scatter for n envs."""
  st = spec.PRESETS[cfg_spec]
  q = jnp.zeros((st.n_states, spec.N_ACTIONS))
  key = jax.random.PRNGKey(0)

  @jax.jit
  def run(q, key):
    def body(i, c):
      q, key = c
      key, k1, k2, k3 = jax.random.split(key, 4)
      s = jax.random.randint(k1, (n,), 0, st.n_states)
      a = jax.random.randint(k2, (n,), 0, spec.N_ACTIONS)
      s2 = jax.random.randint(k3, (n,), 0, st.n_states)
      d = tabular.td_errors(q, s, a, jnp.ones(n), s2, jnp.zeros(n, bool), 0.9)
      return tabular.apply_updates(q, s, a, d, jnp.ones(n, bool), 0.1), key
    return jax.lax.fori_loop(0, ticks, body, (q, key))
  _, steady, _ = _time(run, q, key)
  return steady / ticks


def memory_columns(peak_before: int, stats: dict) -> dict:
  """MiB columns of a row from the device's `memory_stats()` after it and the process's peak
  before it: `live_mem_mib` (bytes in use, the row's backend and carry alive) and
  `peak_mem_mib`, blank (None) unless the row raised the process's peak. {} where the device
  keeps no statistics (XLA CPU)."""
  if "peak_bytes_in_use" not in stats:
    return {}
  peak = stats["peak_bytes_in_use"]
  return {"live_mem_mib": round(stats["bytes_in_use"] / 2**20),
          "peak_mem_mib": round(peak / 2**20) if peak > peak_before else None}


def _device_stats() -> dict:
  return jax.devices()[0].memory_stats() or {}  # XLA CPU keeps none.


def main() -> None:
  p = flags.Parser()
  p.add_argument("--backend", choices=("mjx", "cpu"), default="mjx")
  p.add_argument("--num-envs", type=common.num_envs, nargs="+", default=[64])
  p.add_argument("--ticks", type=common.positive_int, default=50,
                 help="control ticks (20 steps each) timed")
  p.add_argument("--state-spec", default="paper", choices=tuple(spec.PRESETS))
  p.add_argument("--threads", type=common.positive_int, default=None)
  p.add_argument("--physics-impl", nargs="+", choices=flags.PHYSICS_IMPLS, default=["auto"],
                 help="mjx backend: the MJX implementations to time, side by side")
  p.add_argument("--graph-mode", nargs="+", choices=mjx_worlds.GRAPH_MODES, default=[None],
                 help="warp: MJX-Warp's graph modes to time, side by side (default MJX's)")
  p.add_argument("--split", action="store_true", help="also time physics and Q-update alone")
  p.add_argument("--robot", nargs="+", choices=sorted(ROBOTS), default=["v4"],
                 help="physics versions to time, one after another (default the robot, v4)")
  p.add_argument("--out", type=flags.out_path, default=Path("benchmarks/out"))
  p.add_argument("--results", type=Path, default=None, help="append a table to this .md")
  a = p.parse_args()
  outdir.check_appendable(a.results)  # Before the claim: a refusal leaves no dir.
  outdir.claim(a.out, "benchmarks")  # Before any work; never a user's dir.
  rows = []
  impls = a.physics_impl if a.backend == "mjx" else [None]
  runs = [(i, g, n, rb) for rb in a.robot for i in impls
          for g in (a.graph_mode if i == "warp" else [None]) for n in a.num_envs]
  for impl, graph, n, robot_name in runs:
    peak_before = _device_stats().get("peak_bytes_in_use", 0)
    try:
      r = full_tick(a.backend, n, a.ticks, a.state_spec, a.threads, impl, graph, robot_name)
      r["robot"] = robot_name
    except Exception as e:  # Out of device memory ends the sweep, it is a result too.
      print(f"{impl} {graph or ''} num_envs {n}: {type(e).__name__}: {str(e).splitlines()[0][:120]}")
      continue
    if a.split and a.backend == "mjx":
      phys = physics_only(r["_backend"], r["_carry"], a.ticks)
      qup = qupdate_only(a.state_spec, n, a.ticks)
      r["physics_steps_per_s"] = round(n * r["_backend"].cfg.substeps / phys)
      r["qupdate_share_pct"] = round(100 * qup / r["_tick_s"], 2)
      r["physics_share_pct"] = round(100 * phys / r["_tick_s"], 1)
    r.update(memory_columns(peak_before, _device_stats()))
    r = {k: v for k, v in r.items() if not k.startswith("_")}
    r.update(common.versions())
    print(r, flush=True)
    common.write_csv(a.out / "throughput.csv", [r])
    rows.append(r)
  if not rows:
    raise SystemExit(f"throughput: no size ran (first: {a.num_envs[0]} envs)")
  common.plot(a.out / "throughput.png", rows, "num_envs",
              ["env_steps_per_s", "physics_steps_per_s"], f"{a.backend} throughput",
              "env-steps/s")
  if a.results:
    keep = [{k: r[k] for k in r if k not in ("jax", "mujoco", "warp", "python", "host_cpus")}
            for r in rows]
    common.append_results(a.results, f"throughput ({a.backend}, {a.state_spec} spec)", keep)


if __name__ == "__main__":
  errors.run(main)
