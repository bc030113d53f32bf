"""Where a physics step's GPU time goes, function by function, and what more worlds amortise.

  python benchmarks/step_trace.py --num-envs 32768 65536           # on a GPU
  python benchmarks/step_trace.py --prebuild 90                     # its kernels, without a GPU

profile_step.py times the step with parts of it turned off; this reads the step itself. The
worlds are profile_step.py's (random stairs, flippers held at 20/0 deg), put into MuJoCo Warp
directly (`mujoco_warp.put_model` / `make_data`, the model and buffer caps MJX-Warp trains
with; the terrain boxes' poses written into `geom_xpos`, as `mjx_worlds.Worlds.fresh_data`
does) and driven 2 s to their first step. Then one physics step without sensors (19 of a
control tick's 20) and one with them (the tick's last) are each captured as a CUDA graph
with MuJoCo Warp's `EventTracer` on, so the graph records a CUDA event around every function
MuJoCo Warp marks (`event_scope`: kinematics, collision, make_constraint, solve, ...); each
replay steps on from where the last left. Per function, the median over `--steps` replays.
The solve's own iterations run inside a graph-conditional loop, which the tracer does not
enter: the solve is one row, with the iterations its slowest world took beside it
(`--unrolled-solve` launches the cap's iterations one by one instead, so that the trace sees
each line search and update, at the cost of iterating worlds that have converged).
`--jacobian sparse` traces the same constraint rows stored sparse (MuJoCo Warp's dense
layout below 33 dofs is the robot's).

With two sizes or more, each function's time is fitted as fixed + per-world x worlds (least
squares over the sizes): the fixed part (launch latency, the graph-conditional loop's
round trips) is what more worlds amortise, the per-world part is what bounds env-steps/s as
the batch grows (1 / the step's per-world part).

On a machine without CUDA the steps run on Warp's CPU device untraced (whole steps timed):
what the tests and `--prebuild` use.
"""

from __future__ import annotations

import copy
import dataclasses
import statistics
import sys
import time
from pathlib import Path

import common  # First: it puts the repository on sys.path.
import jax
import jax.numpy as jnp
import numpy as np
import profile_step
import solver_outcomes

from mjx_flipper import cli, mjx_worlds, outdir, prebuild


def flatten(trace: dict, prefix: str = "") -> dict[str, float]:
  """`EventTracer.trace()`'s tree ({name: ((ms per call, ...), subtree)}) as {"a/b/c": ms}:
  each function's time summed over its calls, under the path of functions it ran in."""
  rows = {}
  for name, (times, sub) in trace.items():
    path = f"{prefix}{name}"
    rows[path] = float(sum(times))
    rows.update(flatten(sub, path + "/"))
  return rows


def fit(ms_by_size: dict[int, float]) -> tuple[float, float]:
  """(fixed ms, ms per world) of t = fixed + per_world * n, least squares over the sizes
  ({n: ms}, two sizes at least)."""
  n = np.array(sorted(ms_by_size), float)
  t = np.array([ms_by_size[k] for k in sorted(ms_by_size)], float)
  per_world, fixed = np.polyfit(n, t, 1)
  return float(fixed), float(per_world)


@dataclasses.dataclass
class TracedWorlds:
  """`n` worlds in MuJoCo Warp: `model` steps with sensors, `quiet` without (as training's
  first 19 substeps of a tick), `data` their batched state."""
  model: object
  quiet: object
  data: object
  substeps: int


def traced_worlds(n: int, front_deg: float = 20.0, rear_deg: float = 0.0,
                  jacobian: str = "auto", unrolled_solve: bool = False) -> TracedWorlds:
  """profile_step.py's `n` worlds at their start, in MuJoCo Warp on its current device, with
  the flippers' targets set; `jacobian` (a key of solver_outcomes.JACOBIANS): how the
  constraint rows are stored (the robot's: auto). `unrolled_solve`: every one of the cap's
  solver iterations launched in turn (MuJoCo Warp without a graph-conditional loop), so a
  trace sees inside the solve; training's loop stops once every world has converged."""
  from mujoco.mjx.third_party import mujoco_warp as mjw

  # MJX-JAX's worlds: only their C model, terrain and start poses are used.
  cfg, worlds, stair = profile_step.profiled_worlds(n, "jax")
  c_model = copy.copy(worlds.model)
  c_model.opt.jacobian = solver_outcomes.JACOBIANS[jacobian]
  model = mjw.put_model(c_model)
  model.opt.warn_overflow = 0  # As mjx_worlds.Worlds.put: a printf per world and step.
  model.opt.graph_conditional = not unrolled_solve
  quiet = dataclasses.replace(model, opt=dataclasses.replace(model.opt))
  quiet.opt.disableflags = model.opt.disableflags | int(mjw.DisableBit.SENSOR)
  data = mjw.make_data(c_model, nworld=n, naconmax=mjx_worlds.NACON_PER_WORLD * n,
                       njmax=mjx_worlds.NJMAX)
  data.qpos.assign(np.asarray(worlds.start_qpos(stair), np.float32))
  boxes = np.asarray(worlds.ids.box_geoms)
  for field, poses in zip(("geom_xpos", "geom_xmat"), worlds.box_poses(stair)):
    if poses is not None:  # Written as mjx_worlds.Worlds.fresh_data writes them.
      values = getattr(data, field).numpy()
      values[:, boxes] = np.asarray(poses).reshape(values[:, boxes].shape)
      getattr(data, field).assign(values)
  ctrl = worlds.flipper_ctrl(jnp.full((n,), front_deg), jnp.full((n,), rear_deg))
  data.ctrl.assign(np.asarray(ctrl, np.float32))
  return TracedWorlds(model, quiet, data, cfg.substeps)


def tick(w: TracedWorlds) -> None:
  """One control tick as training steps it: substeps - 1 steps without sensors, one with."""
  from mujoco.mjx.third_party import mujoco_warp as mjw
  for _ in range(w.substeps - 1):
    mjw.step(w.quiet, w.data)
  mjw.step(w.model, w.data)


def trace_size(n: int, steps: int, warmup_ticks: int = 20, jacobian: str = "auto",
               unrolled_solve: bool = False) -> list[dict]:
  """Rows {function, num_envs, quiet / sensor step ms (median of `steps` replays), ...} of
  one size (`traced_worlds(n, jacobian=..., unrolled_solve=...)`), on CUDA; the whole step
  only (`function` "step") on Warp's CPU device."""
  import warp as wp
  from mujoco.mjx.third_party import mujoco_warp as mjw
  from mujoco.mjx.third_party.mujoco_warp._src import warp_util

  w = traced_worlds(n, jacobian=jacobian, unrolled_solve=unrolled_solve)
  variant = f"{jacobian} Jacobian" + (", unrolled solve" if unrolled_solve else "")
  cuda = wp.get_device().is_cuda
  if cuda:
    with wp.ScopedCapture(force_module_load=False) as capture:
      tick(w)
    for _ in range(warmup_ticks):  # 2 s: the robots at their first step.
      wp.capture_launch(capture.graph)
  else:
    for _ in range(warmup_ticks):
      tick(w)
  wp.synchronize()
  columns = {}
  for kind, model in (("quiet", w.quiet), ("sensor", w.model)):
    per_function, wall, slowest = {}, [], []
    with warp_util.EventTracer(enabled=cuda) as tracer:
      if cuda:
        with wp.ScopedCapture(force_module_load=False) as capture:
          mjw.step(model, w.data)
      for _ in range(steps):
        t0 = time.perf_counter()
        if cuda:
          wp.capture_launch(capture.graph)
        else:
          mjw.step(model, w.data)
        wp.synchronize()
        wall.append(1e3 * (time.perf_counter() - t0))
        slowest.append(int(w.data.solver_niter.numpy().max()))
        for path, ms in flatten(tracer.trace()).items():
          per_function.setdefault(path, []).append(ms)
    per_function.setdefault("step", wall)  # Untraced (CPU): the whole step, wall clock.
    columns[kind] = ({k: statistics.median(v) for k, v in per_function.items()},
                     statistics.median(wall), statistics.median(slowest))
  quiet, sensor = columns["quiet"][0], columns["sensor"][0]
  step_ms = quiet["step"]
  rows = []
  for path in dict.fromkeys([*quiet, *sensor]):
    rows.append({"function": path, "num_envs": n, "variant": variant,
                 "ms_quiet_step": round(quiet.get(path, 0.0), 4),
                 "ms_sensor_step": round(sensor.get(path, 0.0), 4),
                 "share_of_quiet_step_pct": round(100 * quiet.get(path, 0.0) / step_ms, 1),
                 "slowest_world_iterations_median": ""})
  rows.append({"function": "(wall clock, graph replay + sync)", "num_envs": n,
               "variant": variant,
               "ms_quiet_step": round(columns["quiet"][1], 4),
               "ms_sensor_step": round(columns["sensor"][1], 4),
               "share_of_quiet_step_pct": "",
               "slowest_world_iterations_median": columns["quiet"][2]})
  return rows


def fit_rows(rows: list[dict]) -> list[dict]:
  """Per function traced at two sizes or more: its fixed and per-world parts (quiet step),
  and the env-steps/s the step's per-world part alone would allow."""
  by_function = {}
  for r in rows:
    if not r["function"].startswith("("):
      by_function.setdefault(r["function"], {})[r["num_envs"]] = r["ms_quiet_step"]
  out = []
  for function, ms_by_size in by_function.items():
    if len(ms_by_size) < 2:
      continue
    fixed, per_world = fit(ms_by_size)
    bound = round(1 / (per_world * 1e-3)) if function == "step" and per_world > 0 else ""
    out.append({"function": function, "sizes": len(ms_by_size),
                "fixed_us": round(1e3 * fixed, 1), "ns_per_world": round(1e6 * per_world, 2),
                "env_steps_per_s_bound": bound})
  return out


def main(argv=None) -> int:
  p = cli.Parser()
  p.add_argument("--num-envs", type=common.num_envs, nargs="+", default=[32768, 65536])
  p.add_argument("--steps", type=common.positive_int, default=20,
                 help="replays of each traced step (the median is reported)")
  p.add_argument("--jacobian", choices=list(solver_outcomes.JACOBIANS), default="auto",
                 help="how the constraint rows are stored (the robot's: auto, i.e. dense)")
  p.add_argument("--unrolled-solve", action="store_true",
                 help="launch every one of the solve's iterations in turn (no graph-"
                 "conditional loop), so that the trace splits the solve into its line "
                 "searches and updates; slower than training's solve, which stops once every "
                 "world has converged")
  p.add_argument("--csv", type=Path, default=None, help="append every row to this CSV")
  p.add_argument("--results", type=Path, default=None, help="append the tables to this .md")
  p.add_argument("--prebuild", type=prebuild.parse_archs, default=None, metavar="ARCH",
                 help="time nothing: build this trace's CUDA kernels for these architectures "
                 "(e.g. 90) on this machine's CPU into the per-user cache (as python -m "
                 "mjx_flipper.prebuild does for training)")
  a = p.parse_args(argv)
  # JAX only samples the stairs and poses: on the host, so that it takes no GPU memory from
  # Warp (JAX would reserve most of it on first use).
  jax.config.update("jax_platforms", "cpu")
  outdir.check_appendable_or_exit(a.results)
  outdir.check_appendable_or_exit(a.csv, "--csv")
  from mjx_flipper import cache
  cache.enable_warp_cache()  # Before Warp initialises: the per-user kernel cache.
  if a.prebuild:
    def one_small_trace() -> None:
      trace_size(2, 1, warmup_ticks=1, jacobian=a.jacobian, unrolled_solve=a.unrolled_solve)
    return prebuild.prebuild_program(a.prebuild, one_small_trace, p.error, "the step trace")
  rows = []
  for n in a.num_envs:
    size_rows = trace_size(n, a.steps, jacobian=a.jacobian, unrolled_solve=a.unrolled_solve)
    for r in size_rows:
      print(r, flush=True)
    if a.csv:
      common.write_csv(a.csv, size_rows)
    rows += size_rows
  fits = fit_rows(rows)
  for r in fits:
    print(r, flush=True)
  if a.results:
    import warp as wp
    device = wp.get_device().name  # JAX ran on the host; the steps ran on Warp's device.
    common.append_results(a.results, "physics step trace (MuJoCo Warp events)", rows, device)
    if fits:
      common.append_results(a.results, "physics step trace: fixed and per-world parts", fits,
                            device)
  return 0


if __name__ == "__main__":
  sys.exit(main())
