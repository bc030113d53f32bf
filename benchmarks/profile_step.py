"""Where the physics time goes: the same worlds stepped with one part of MJX's step turned off.

  python benchmarks/profile_step.py --num-envs 4096 --ticks 20 --results benchmarks/RESULTS.md
  python benchmarks/profile_step.py --physics-impl warp --num-envs 32768   # MJX-Warp, on a GPU

Each variant steps the same batch of random-stair worlds from the same state (2 s into an
episode, robots at their first step) for `--ticks` control ticks of 20 physics steps, with fixed
flipper targets; each is its own compile (the C model with other options, put on the device
as training puts it: `mjx_worlds.Worlds.put`), the time is steady state. Differences between
variants give the shares: collision = no-constraint - no-contact, solver = trained -
no-constraint, rangefinders (when read every substep) = sensors-every-substep - trained.
The iteration-cap, tolerance and CG variants time the candidate solver levers; under Warp,
the buffer variants time smaller contact / constraint-row caps (`BUFFERS`). `--only WORD...`
keeps a call short.
`--solver-iterations` also reports how many iterations the solve takes per world and, what a
GPU's step waits for, the slowest world's per step (`solver_iterations`), for the trained model
and each solver variant timed (caps, tolerances, CG).
`--prebuild 90` times nothing: it steps the variants asked for on Warp's CPU device and builds
their CUDA kernels for sm_90 into the per-user cache (as `python -m mjx_flipper.prebuild`
does for training), so that a GPU call of the same variants only times them.
Variants that change the physics (iterations, solver, no contact) are for profiling only; solver settings that training uses
must also pass tests/physics/test_robot.py.
"""

from __future__ import annotations

import argparse
import copy
import sys
import time
from pathlib import Path

import common
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from mjx_flipper import prebuild
from mjx_flipper.core import randomize, spec, task
from mjx_flipper.io import errors, outdir
from mjx_flipper.physics import mjx_worlds
from mjx_flipper.training import flags  # noqa: E402

OFF = mujoco.mjtDisableBit


def variants(model: mujoco.MjModel) -> dict[str, tuple[mujoco.MjModel, bool]]:
  """name -> (the C model with that variant's options, sensors on every substep)."""
  def opt(**kw):
    m = copy.copy(model)
    for k, v in kw.items():
      setattr(m.opt, k, v)
    return m
  disabled = model.opt.disableflags
  return {
      "trained (sensors on last substep)": (model, False),
      "sensors every substep": (model, True),
      "no sensors": (opt(disableflags=disabled | OFF.mjDSBL_SENSOR), False),
      # 6 and 5 keep the converged outcomes of solver_outcomes.py's 40 pairs, 4 does not.
      "solver iterations 6/6": (opt(iterations=6, ls_iterations=6), False),
      "solver iterations 5/5": (opt(iterations=5, ls_iterations=5), False),
      "solver iterations 4/4": (opt(iterations=4, ls_iterations=4), False),
      "CG solver instead of Newton": (opt(solver=mujoco.mjtSolver.mjSOL_CG), False),
      "CG solver, iterations 8/8": (opt(solver=mujoco.mjtSolver.mjSOL_CG, iterations=8,
                                        ls_iterations=8), False),
      # A looser stop: the tolerance is a model value, not baked into a kernel (no new
      # kernels to build); 1e-5 to 1e-3 keep the converged outcomes (solver_outcomes.py).
      "solver tolerance 1e-5": (opt(tolerance=1e-5), False),
      "solver tolerance 1e-4": (opt(tolerance=1e-4), False),
      "solver tolerance 1e-3": (opt(tolerance=1e-3), False),
      "solver iterations 2/2": (opt(iterations=2, ls_iterations=2), False),
      "solver iterations 1/1": (opt(iterations=1, ls_iterations=1), False),
      "no constraint solve (collision kept)": (
          opt(disableflags=disabled | OFF.mjDSBL_CONSTRAINT), False),
      "no contact (no collision, no solve)": (
          opt(disableflags=disabled | OFF.mjDSBL_CONTACT | OFF.mjDSBL_CONSTRAINT), False),
  }


def data_for(worlds: mjx_worlds.Worlds, data: mjx.Data) -> mjx.Data:
  """`data`'s state in the shapes of `worlds.mx` (MJX-JAX: no contact, no efc rows; Warp's
  buffers are the same for every option)."""
  if worlds.impl == "warp":
    return jax.tree.map(lambda x: jnp.array(x, copy=True), data)
  n = data.qpos.shape[0]
  fresh = jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), mjx.make_data(worlds.mx))
  fresh = fresh.replace(qpos=data.qpos, qvel=data.qvel, qacc_warmstart=data.qacc_warmstart)
  return jax.tree.map(lambda x: jnp.array(x, copy=True), fresh)


def solver_iterations(w: mjx_worlds.Worlds, geom_pos, ctrl, start: mjx.Data,
                      ticks: int) -> np.ndarray:
  """(ticks, n) iterations each world's constraint solve took at the last physics step of
  each control tick from `start`. A world stops iterating once it has converged (to
  `opt.tolerance`) or reached `opt.iterations`; MuJoCo Warp, under the graph-conditional loop
  MJX puts it in, stops launching iterations once every world has: a batch's step costs the
  iterations of its slowest world.

  One jitted tick per call, read on the host: on CUDA the Warp fields a `lax.scan` of ticks
  returns (`_impl.solver_niter`, `_impl.nefc`) read all zeros (H200, 2026-12-20),
  while the same tick jitted alone reads them (256 worlds: mean 1.47, max 7)."""
  tick = jax.jit(lambda d: w.step(geom_pos, d, ctrl))
  niter, d = [], start
  for _ in range(ticks):
    d = tick(d)
    niter.append(np.asarray(d._impl.solver_niter))  # Data.solver_niter is deprecated.
  return np.stack(niter)


def iterations_row(variant: str, impl: str, model: mujoco.MjModel, niter: np.ndarray) -> dict:
  """The summary `--solver-iterations` prints of `solver_iterations`' (ticks, n) array, the
  solve of `model` (the variant's C model)."""
  slowest, cap = niter.max(axis=1), int(model.opt.iterations)
  return {"variant": variant, "impl": impl, "num_envs": niter.shape[1], "ticks": niter.shape[0],
          "cap": cap, "tolerance": float(model.opt.tolerance),
          "mean": round(float(niter.mean()), 2),
          "p99": float(np.percentile(niter, 99)), "max": int(niter.max()),
          "slowest_world_median": float(np.median(slowest)),
          "steps_with_a_world_at_cap_pct": round(100 * float((slowest >= cap).mean()), 1)}


# Warp's contact pool and constraint rows per world, smaller than the caps training uses
# (`mjx_worlds.NACON_PER_WORLD` / `NJMAX`, 32 / 160): the measured worst world held 18 / 72
# (benchmarks/contact_budget.py). What the caps cost is what these rows save.
BUFFERS = {"warp buffers 24 contacts / 96 rows per world": (24, 96),
           "warp buffers 18 contacts / 72 rows per world (the measured worst)": (18, 72)}


def main() -> None:
  p = flags.Parser()
  p.add_argument("--num-envs", type=common.num_envs, default=4096)
  p.add_argument("--ticks", type=common.positive_int, default=20)
  p.add_argument("--physics-impl", choices=mjx_worlds.IMPLS, default="jax",
                 help="jax: MJX-JAX (its belts through the surfacevel shim, as in training); "
                 "warp: MJX-Warp")
  p.add_argument("--only", nargs="+", default=None, metavar="WORD",
                 help="time only the variants whose name holds one of these words (the "
                 "trained one always: the others are relative to it)")
  p.add_argument("--solver-iterations", action="store_true",
                 help="also report the solve's iterations per world and the slowest world's "
                 "per step, of the trained model and of each solver variant timed")
  p.add_argument("--results", type=Path, default=None, help="append a table to this .md")
  p.add_argument("--prebuild", type=prebuild.parse_archs, default=None, metavar="ARCH",
                 help="time nothing: build the CUDA kernels of the variants asked for these "
                 "architectures (e.g. 90) on this machine's CPU, into the per-user cache a GPU "
                 "run of this command reads (as python -m mjx_flipper.prebuild does for "
                 "training: the kernels do not depend on --num-envs)")
  a = p.parse_args()
  outdir.check_appendable(a.results)
  if a.prebuild:
    if a.physics_impl != "warp":
      p.error("--prebuild builds MJX-Warp's kernels: give --physics-impl warp")
    small = argparse.Namespace(**{**vars(a), "num_envs": 2, "ticks": 1, "results": None})
    sys.exit(prebuild.prebuild_program(a.prebuild, lambda: profile(small), p.error,
                                       "the profile"))
  profile(a)


def profiled_worlds(n: int, impl: str) -> tuple[task.EnvConfig, mjx_worlds.Worlds, task.Stairs]:
  """The profile's `n` worlds (`impl`): the mixed schedule's random stairs, seed 0."""
  cfg = task.EnvConfig(state=spec.TINY, schedule="mixed")
  worlds = mjx_worlds.Worlds(cfg, n, impl=impl)
  return cfg, worlds, randomize.sample_stairs(cfg, jax.random.PRNGKey(0), n, jnp.zeros((), int))


def profile(a: argparse.Namespace) -> None:
  """Times the variants `a` asks for (main's flags) and prints / appends their rows."""
  cfg, worlds, stair = profiled_worlds(a.num_envs, a.physics_impl)
  geom_pos = worlds.geom_pos(stair)
  ctrl = worlds.flipper_ctrl(jnp.full((a.num_envs,), 20.0), jnp.zeros((a.num_envs,)))

  def stepper(w: mjx_worlds.Worlds, every: bool, ticks: int):
    return jax.jit(lambda data: jax.lax.fori_loop(
        0, ticks, lambda _, d: w.step(geom_pos, d, ctrl, None, every), data))

  def at_first_step(w: mjx_worlds.Worlds) -> mjx.Data:
    return stepper(w, False, 20)(w.fresh_data(stair))  # 2 s: at the first step.

  data = at_first_step(worlds)
  # name -> (worlds, the C model stepped, sensors every substep, start state)
  wanted = lambda name: (a.only is None or name.startswith("trained")
                         or any(word in name for word in a.only))
  runs = {name: (worlds, model, every, None)
          for name, (model, every) in variants(worlds.model).items() if wanted(name)}
  for name, (nacon, njmax) in BUFFERS.items():
    if worlds.impl == "warp" and wanted(name):
      w = mjx_worlds.Worlds(cfg, a.num_envs, impl="warp", nacon_per_world=nacon, njmax=njmax)
      runs[name] = (w, w.model, False, at_first_step(w))
  rows, iteration_rows, base = [], [], None
  for name, (w, model, every, own_start) in runs.items():
    own_mx = w.mx  # The worlds' trained model, back after this variant.
    if model is not w.model:
      w.mx = w.put(model)
    run = stepper(w, every, a.ticks)
    first_state = data if own_start is None else own_start
    start = data_for(w, first_state)
    t0 = time.perf_counter()
    jax.block_until_ready(run(start))
    first = time.perf_counter() - t0
    steady = float("inf")
    for _ in range(3):  # The best of three: other load on the host only ever slows a run.
      start = data_for(w, first_state)
      t0 = time.perf_counter()
      jax.block_until_ready(run(start))
      steady = min(steady, time.perf_counter() - t0)
    steps_per_s = a.num_envs * cfg.substeps * a.ticks / steady
    base = base or steady
    rows.append({"variant": name, "impl": w.impl, "num_envs": a.num_envs,
                 "compile_s": round(first - steady, 1),
                 "ms_per_step": round(1e3 * steady / (cfg.substeps * a.ticks), 3),
                 "env_steps_per_s": round(steps_per_s), "time_vs_trained": round(steady / base, 3)})
    print(rows[-1], flush=True)
    # The trained model and the variants that change only its solve (caps, tolerances, CG):
    # same worlds, same start, same disable flags.
    solve_only = own_start is None and not every and (
        model.opt.disableflags == worlds.model.opt.disableflags)
    if a.solver_iterations and solve_only:
      niter = solver_iterations(w, geom_pos, ctrl, data_for(w, data), a.ticks)
      iteration_rows.append(iterations_row(name, w.impl, model, niter))
      print(iteration_rows[-1], flush=True)
    w.mx = own_mx
  if a.results:
    common.append_results(a.results, f"physics profile (mjx, {worlds.impl})", rows)
    if iteration_rows:
      common.append_results(a.results, f"solver iterations (mjx, {worlds.impl})",
                            iteration_rows)


if __name__ == "__main__":
  errors.run(main)
