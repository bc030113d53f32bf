"""Where the physics time goes: the same worlds stepped with one part of MJX's step turned off.

  python benchmarks/profile_step.py --num-envs 4096 --ticks 20 --results benchmarks/RESULTS.md

Each variant steps the same batch of random-stair worlds from the same state (2 s into an
episode, robots at their first step) for `--ticks` control ticks of 20 physics steps, with fixed
flipper targets; each is its own compile, the time is steady state. Differences between
variants give the shares: collision = no-constraint - no-contact, solver = trained -
no-constraint, rangefinders (when read every substep) = sensors-every-substep - trained.
The CG and 2/2 variants time the candidate solver levers. Variants that change the physics
(iterations, solver, no contact) are for profiling only; solver settings that training uses
must also pass tests/test_robot.py.
"""

from __future__ import annotations

import time
from pathlib import Path

import common
from mjx_flipper import cli, outdir  # noqa: E402
import jax
import jax.numpy as jnp
from mujoco import mjx

from mjx_flipper import mjx_backend, mjx_worlds, randomize, spec, task

OFF = mjx.DisableBit


def variants(mx: mjx.Model) -> dict[str, tuple[mjx.Model, bool]]:
  """name -> (model, sensors on every substep)."""
  flags = mx.opt.disableflags
  opt = lambda **kw: mx.tree_replace({f"opt.{k}": v for k, v in kw.items()})
  return {
      "trained (sensors on last substep)": (mx, False),
      "sensors every substep": (mx, True),
      "previous setting: iterations 6/6, sensors every substep": (
          opt(iterations=6, ls_iterations=6), True),
      "no sensors": (opt(disableflags=flags | OFF.SENSOR), False),
      "solver iterations 4/4 (the trained setting again: a noise check)": (
          opt(iterations=4, ls_iterations=4), False),
      "CG solver instead of Newton": (opt(solver=mjx.SolverType.CG), False),
      "CG solver, iterations 8/8": (opt(solver=mjx.SolverType.CG, iterations=8,
                                        ls_iterations=8), False),
      "solver iterations 2/2": (opt(iterations=2, ls_iterations=2), False),
      "solver iterations 1/1": (opt(iterations=1, ls_iterations=1), False),
      "no constraint solve (collision kept)": (opt(disableflags=flags | OFF.CONSTRAINT), False),
      "no contact (no collision, no solve)": (opt(disableflags=flags | OFF.CONTACT
                                                  | OFF.CONSTRAINT), False),
  }


def stepper(mx: mjx.Model, every_substep: bool, substeps: int, ticks: int, surfacevel):
  def one_world(m, d, c):
    tick = lambda _, x: mjx_worlds.step_tick(m, x, substeps, every_substep, surfacevel)
    return jax.lax.fori_loop(0, ticks, tick, d.replace(ctrl=c))

  @jax.jit
  def run(geom_pos, data, ctrl):
    model, in_axes = randomize.stair_model(mx, geom_pos)
    return jax.vmap(one_world, in_axes=(in_axes, 0, 0))(model, data, ctrl)
  return run


def data_for(mx: mjx.Model, data: mjx.Data) -> mjx.Data:
  """`data`'s state in the shapes of model `mx` (no contact or constraint: no efc rows)."""
  n = data.qpos.shape[0]
  fresh = jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), mjx.make_data(mx))
  fresh = fresh.replace(qpos=data.qpos, qvel=data.qvel, qacc_warmstart=data.qacc_warmstart)
  return jax.tree.map(lambda x: jnp.array(x, copy=True), fresh)


def main() -> None:
  p = cli.Parser()
  p.add_argument("--num-envs", type=common.num_envs, default=4096)
  p.add_argument("--ticks", type=common.positive_int, default=20)
  p.add_argument("--results", type=Path, default=None, help="append a table to this .md")
  a = p.parse_args()
  outdir.check_appendable_or_exit(a.results)
  cfg = task.EnvConfig(state=spec.TINY, schedule="mixed")
  # The JAX impl, whose options (solver, iterations, flags) the variants change; its belts
  # move through the surfacevel shim, as in training.
  backend = mjx_backend.MjxBackend(cfg, a.num_envs, devices=1, impl="jax")
  carry = backend.init(jax.random.PRNGKey(0))
  worlds = backend.worlds
  ctrl = worlds.ctrl(carry.env)
  sv = worlds.surfacevel
  data = stepper(worlds.mx, False, cfg.substeps, 10, sv)(carry.geom_pos, carry.data, ctrl)
  rows, base = [], None
  for name, (mx, every) in variants(worlds.mx).items():
    run = stepper(mx, every, cfg.substeps, a.ticks, sv)
    start = data_for(mx, data)
    t0 = time.perf_counter()
    jax.block_until_ready(run(carry.geom_pos, start, ctrl))
    first = time.perf_counter() - t0
    steady = float("inf")
    for _ in range(3):  # The best of three: other load on the host only ever slows a run.
      t0 = time.perf_counter()
      jax.block_until_ready(run(carry.geom_pos, start, ctrl))
      steady = min(steady, time.perf_counter() - t0)
    steps_per_s = a.num_envs * cfg.substeps * a.ticks / steady
    base = base or steady
    rows.append({"variant": name, "num_envs": a.num_envs, "compile_s": round(first - steady, 1),
                 "ms_per_step": round(1e3 * steady / (cfg.substeps * a.ticks), 3),
                 "env_steps_per_s": round(steps_per_s), "time_vs_trained": round(steady / base, 3)})
    print(rows[-1], flush=True)
  if a.results:
    common.append_results(a.results, "physics profile (mjx)", rows)


if __name__ == "__main__":
  main()
