"""MJX (both implementations) steps the same robot as C MuJoCo: poses, outcomes, sensors."""

import mujoco
import numpy as np
import pytest

from mjx_flipper.core import measure, randomize, reward, task, world
from mjx_flipper.physics import mjx_worlds, sim
from mjx_flipper.training import mjx_backend
from terrains import stairs

pytestmark = pytest.mark.slow  # Every test here starts CLIs or long MJX runs.

CFG = task.EnvConfig()
# (stair, pose) pairs for the outcome test: random stairs of the training distribution, both
# directions, two fixed poses.
N_STAIRS = 10
POSES = ((45.0, 45.0), (40.0, 0.0))
EPISODE_S = 20.0
# The 40 pairs' episodes: every C success reaches the goal by 9.4 s and every tip comes by
# 4.5 s, and no stall reaches it by 20 s, so 12 s leaves each C outcome as it is at 20 s
# (MJX's run is most of what this test costs).
PAIR_EPISODE_S = 12.0


def _pairs():
  rng = np.random.default_rng(7)
  rows = []
  for i in range(N_STAIRS):
    rise, tread = rng.uniform(*stairs.RANDOM_RISE), rng.uniform(*stairs.RANDOM_TREAD)
    for direction in (task.CLIMB, task.DESCEND):
      for front, rear in POSES:
        rows.append((rise, tread, direction, front, rear))
  return rows


def _stairs_of(rows):
  return randomize.stairs_of([_c_stair(*r[:3]) for r in rows])


def _c_stair(rise, tread, direction):
  return stairs.stairs(stairs.RANDOM_STEPS, rise, tread,
                       "climb" if direction == task.CLIMB else "descend")


def _outcome(goal: bool, tipped: bool) -> str:
  return "tip" if tipped else ("success" if goal else "stall")


def _mjx_outcomes(impl, rows, seconds):
  worlds = mjx_worlds.Worlds(CFG, len(rows), impl=impl)
  st = _stairs_of(rows)
  a = np.array(rows)
  trace = np.asarray(worlds.rollout_fixed(st, a[:, 3], a[:, 4], int(seconds / CFG.control_dt)))
  meas = measure.from_sensordata(trace, worlds.ids)
  out = []
  for k, (rise, tread, direction, _, _) in enumerate(rows):
    edge = _c_stair(rise, tread, direction).last_edge
    reached = np.flatnonzero(meas.pos[:, k, 0] > world.goal_x(edge))
    end = reached[0] + 1 if reached.size else trace.shape[0]  # C stops at the goal too.
    tipped = bool(np.any(reward.tipped(CFG.reward, meas.roll[:end, k], meas.pitch[:end, k])))
    out.append(_outcome(reached.size > 0, tipped))
  return out, trace, worlds


def _c_outcome(rise, tread, direction, front, rear, seconds):
  cs = sim.CpuSim(_c_stair(rise, tread, direction))
  tr = cs.run(sim.fixed(front, rear, CFG.speed), seconds, CFG.control_dt, stop=cs.reached_goal)
  tipped = bool(np.any(reward.tipped(CFG.reward, tr.roll, tr.pitch)))
  return _outcome(cs.reached_goal(cs.measurement()), tipped)


@pytest.mark.parametrize("impl", mjx_worlds.IMPLS)
def test_base_and_rangefinders_match_c_mujoco_after_one_second(impl):
  rows = [(0.12, 0.18, task.CLIMB, 45.0, 45.0), (0.2, 0.16, task.DESCEND, 40.0, 0.0),
          (0.25, 0.15, task.CLIMB, 20.0, -20.0), (0.0, 0.2, task.CLIMB, 0.0, 0.0)]
  _, trace, backend = _mjx_outcomes(impl, rows, 1.0)
  ids = backend.ids
  for k, (rise, tread, direction, front, rear) in enumerate(rows):
    cs = sim.CpuSim(_c_stair(rise, tread, direction))
    start = cs.data.sensordata.copy()
    cs.apply(sim.Command(front, rear, CFG.speed))
    mujoco.mj_step(cs.model, cs.data, nstep=int(1.0 / cs.model.opt.timestep))
    for sd_mjx, sd_c in ((trace[0, k], start), (trace[-1, k], cs.data.sensordata)):
      m_mjx, m_c = (measure.from_sensordata(np.asarray(x, np.float64), ids) for x in (sd_mjx, sd_c))
      np.testing.assert_allclose(m_mjx.pos, m_c.pos, atol=0.02)  # Base within 2 cm.
      hit_mjx, hit_c = np.isfinite(m_mjx.ranges), np.isfinite(m_c.ranges)
      np.testing.assert_array_equal(hit_mjx, hit_c)  # Misses agree ...
      np.testing.assert_allclose(m_mjx.ranges[hit_c], m_c.ranges[hit_c], atol=0.01)  # ... hits 1 cm.
    assert cs.data.qpos[0] - start[ids.gps_adr] > 0.2  # The belts drove it (0.3 m/s).


@pytest.mark.parametrize("impl", mjx_worlds.IMPLS)
def test_mjx_and_c_mujoco_agree_on_outcomes_of_40_stair_pose_pairs(impl):
  rows = _pairs()
  assert len(rows) == 40
  mjx_out, _, _ = _mjx_outcomes(impl, rows, PAIR_EPISODE_S)
  c_out = [_c_outcome(*r, PAIR_EPISODE_S) for r in rows]
  agree = sum(a == b for a, b in zip(mjx_out, c_out))
  print(f"{impl} vs C: {agree} of {len(rows)} (stair, pose) outcomes agree; C: "
        f"{ {o: c_out.count(o) for o in set(c_out)} }")
  assert agree >= 0.95 * len(rows)
  assert len(set(c_out)) > 1  # The set holds both passes and failures, or it tests little.


# (kind, count, rise, tread, direction, seed, front, rear): gaps, ramps, rubble and blocks
# where the pose decides (C MuJoCo: tests/physics/test_families.py) and where it does not. Each C
# outcome holds with the rise +-2 cm, the start moved +-5 cm or turned +-3 deg (checked on
# physics v4; a knife edge there would test noise, not MJX).
KIND_PAIRS = [("ramp", 1, 0.45, 0.45 / np.tan(np.deg2rad(41)), "climb", 0, 0.0, 0.0),
              ("ramp", 1, 0.45, 0.45 / np.tan(np.deg2rad(41)), "climb", 0, 0.0, -40.0),
              ("gap", 1, 0.30, 0.55, "climb", 0, -40.0, -40.0),
              ("gap", 1, 0.30, 0.55, "climb", 0, 0.0, 0.0),
              ("rubble", 8, 0.20, 0.35, "climb", 1, 40.0, 40.0),
              ("rubble", 8, 0.20, 0.35, "climb", 1, 0.0, 0.0),
              ("ramp", 1, 0.45, 0.45, "descend", 0, 0.0, 0.0),
              ("ramp", 1, 0.40, 1.20, "climb", 0, 40.0, 0.0),
              # Blocks, each its own size (geom_size per world): passed in 12 s, or stuck at
              # the first block (C: furthest x -0.13 m; -0.13 to 0.08 m over the neighbours).
              ("blocks", 4, 0.1152, 0.4474, "climb", 1004882659, 0.0, 0.0),
              ("blocks", 5, 0.1124, 0.3541, "climb", 1067027577, 40.0, -20.0),
              ("blocks", 8, 0.1420, 0.6655, "climb", 723017325, 0.0, 0.0),
              ("blocks", 5, 0.1124, 0.3541, "climb", 1067027577, -20.0, 20.0)]


@pytest.mark.parametrize("impl", mjx_worlds.IMPLS)
def test_mjx_and_c_agree_on_gaps_ramps_rubble_and_blocks(impl):
  """Turned, spaced and sized boxes (`terrains.shapes`) are the same worlds in MJX as in C:
  every outcome agrees, the base heights after 2 s within 2 cm, and a robot stuck at a block
  is stuck at the block C's is (a box of the model's size there would stop it at another):
  its furthest x within 0.3 m, less than the 0.35 m between blocks. Not closer: stuck on v4 the
  robot rocks over the block, and C's own furthest x moves 0.21 m with 2 cm of rise."""
  cfg = task.EnvConfig(terrain="blocks", world=world.WorldConfig(n_boxes=8))
  terrains = [stairs.terrain(*p[:5], seed=p[5], n_boxes=8) for p in KIND_PAIRS]
  worlds = mjx_worlds.Worlds(cfg, len(terrains), impl=impl)
  trace = np.asarray(worlds.rollout_fixed(randomize.stairs_of(terrains),
                                          [p[6] for p in KIND_PAIRS], [p[7] for p in KIND_PAIRS],
                                          int(EPISODE_S / CFG.control_dt)))
  meas = measure.from_sensordata(trace, worlds.ids)
  c_out = []
  for k, (s, p) in enumerate(zip(terrains, KIND_PAIRS)):
    reached = bool(np.any(meas.pos[:, k, 0] > world.goal_x(s.last_edge)))
    cs = sim.CpuSim(s, world.WorldConfig(n_boxes=8))
    tr = cs.run(sim.fixed(p[6], p[7], CFG.speed), EPISODE_S, CFG.control_dt,
                stop=cs.reached_goal)
    c_out.append(cs.reached_goal(cs.measurement()))
    assert reached == c_out[-1], p
    np.testing.assert_allclose(meas.pos[20, k, 2], tr.pos[20, 2], atol=0.02)
    if p[0] == "blocks" and not reached:
      np.testing.assert_allclose(meas.pos[:, k, 0].max(), tr.pos[:, 0].max(), atol=0.3)
  assert set(c_out) == {True, False}


def test_the_mjx_trainer_learns_on_ramps_with_turned_boxes():
  """The batched trainer's tick on a terrain that turns boxes: each world's ramp in the model
  it steps (geom_quat per world), robots that climb it, a table that learns."""
  import jax

  from mjx_flipper.core import spec
  from terrains import shapes
  cfg = task.EnvConfig(state=spec.TINY, terrain="ramps", schedule="climb",
                       world=world.WorldConfig(n_boxes=randomize.n_boxes_for("ramps")))
  backend = mjx_backend.MjxBackend(cfg, 2, devices=1, impl="jax")
  carry = backend.init(jax.random.PRNGKey(0))
  quat = np.asarray(backend.worlds.geom_quat(carry.env.stair))[:, backend.ids.box_geoms[0]]
  assert backend.worlds.turns_boxes and not np.allclose(quat, [1, 0, 0, 0])  # The slope is turned.
  rise = np.asarray(carry.env.stair.rise)
  z0 = np.asarray(carry.data.qpos[:, 2])
  carry, episodes = backend.run(carry, 150)  # 15 s: a ramp at 0.3 m/s is 2-3 m long.
  assert (np.asarray(carry.env.stair.kind) == shapes.RAMP).all()
  done = np.asarray(episodes.done)
  assert done.any() and np.asarray(episodes.success)[done].any()
  assert np.count_nonzero(np.asarray(backend.agent.table(carry.train.agent))) > 0
  assert np.all(np.isfinite(np.asarray(carry.data.qpos)))
  assert rise.min() >= 0.30 and z0.max() < 0.3  # Started at the foot, below the landing.


def test_the_mjx_trainer_steps_blocks_of_their_own_size():
  """The batched trainer's tick on blocks: each world's boxes in the model it steps have that
  world's sizes (and bounds), the robots drive into them, and the table learns."""
  import jax

  from mjx_flipper.core import spec
  from terrains import shapes
  cfg = task.EnvConfig(state=spec.TINY, terrain="blocks", schedule="climb",
                       world=world.WorldConfig(n_boxes=randomize.n_boxes_for("blocks")))
  backend = mjx_backend.MjxBackend(cfg, 2, devices=1, impl="jax")
  carry = backend.init(jax.random.PRNGKey(0))
  shape = backend.worlds.step_shape(carry.env.stair)
  boxes = backend.ids.box_geoms
  sizes = np.asarray(shape["geom_size"])[:, boxes]
  expected = np.asarray(randomize.terrain_of(carry.env.stair, cfg.world.n_boxes).box_size)
  np.testing.assert_allclose(sizes, expected, atol=1e-6)
  assert np.all(sizes[:, 0, 2] * 2 <= 0.15) and not np.allclose(sizes[0], sizes[1])  # Own sizes.
  np.testing.assert_allclose(np.asarray(shape["geom_rbound"])[:, boxes],
                             np.linalg.norm(expected, axis=-1), rtol=1e-6)
  x0 = np.asarray(carry.data.qpos[:, 0])
  carry, _ = backend.run(carry, 60)  # 6 s at 0.3 m/s: into the first blocks, not past.
  assert (np.asarray(carry.env.stair.kind) == shapes.BLOCKS).all()
  assert np.all(np.isfinite(np.asarray(carry.data.qpos)))
  assert np.max(np.asarray(carry.data.qpos[:, 0]) - x0) > 0.5
  assert np.count_nonzero(np.asarray(backend.agent.table(carry.train.agent))) > 0


def test_warp_contact_buffers_hold_the_busiest_world_measured():
  """MJX-Warp drops contacts past its pool and rows past `njmax` silently (its overflow
  warnings are off for speed): the caps must hold the busiest world of
  benchmarks/contact_budget.py, a 0.49 m ramp climbed with flat flippers, with headroom."""
  import mujoco

  from mjx_flipper.evaluation import heldout
  rows = [heldout.Row("ramps", "climb", 1, 0.4863, 0.7199), heldout.Row("gaps", "climb", 1,
                                                                       0.2509, 0.1006)]
  for row in rows:
    cs = sim.CpuSim(heldout.stair_of(row))
    cs.apply(sim.fixed(0.0, 0.0, CFG.speed)(0.0, None))
    most_contacts = most_rows = 0
    for _ in range(int(EPISODE_S / cs.model.opt.timestep)):
      mujoco.mj_step(cs.model, cs.data)
      most_contacts, most_rows = max(most_contacts, cs.data.ncon), max(most_rows, cs.data.nefc)
      if cs.reached_goal(cs.measurement()):
        break
    assert 12 <= most_contacts <= mjx_worlds.NACON_PER_WORLD / 1.5, (row, most_contacts)
    assert most_rows <= mjx_worlds.NJMAX / 1.5, (row, most_rows)


def test_warp_buffers_are_sized_per_world_as_asked():
  """`Worlds(nacon_per_world=, njmax=)` (benchmarks/profile_step.py's buffer rows): the pool
  holds that many contacts per world of the batch, each world that many constraint rows."""
  pytest.importorskip("warp")
  impl = mjx_worlds.Worlds(CFG, 3, impl="warp", nacon_per_world=5, njmax=20).template._impl
  assert (impl.naconmax, impl.njmax) == (15, 20)
  assert impl.efc__force.shape == (3, 20) and impl.contact__dist.shape == (15,)


@pytest.mark.parametrize("impl", mjx_worlds.IMPLS)
def test_a_model_put_with_other_options_is_what_the_worlds_step(impl):
  """`Worlds.put` (benchmarks/profile_step.py's variants): a C model with contacts switched
  off, put on the worlds, lets the robots fall through the floor; the trained one holds them."""
  import copy

  import jax
  import jax.numpy as jnp
  import mujoco
  worlds = mjx_worlds.Worlds(CFG, 2, impl=impl)
  stair = randomize.stairs_of([stairs.stairs(1, 0.0, 0.3)] * 2)
  geom_pos, start = worlds.geom_pos(stair), worlds.fresh_data(stair)
  ctrl = worlds.flipper_ctrl(jnp.zeros(2), jnp.zeros(2))
  run = jax.jit(lambda d: jax.lax.fori_loop(0, 5, lambda _, x: worlds.step(geom_pos, x, ctrl), d))
  z0 = np.asarray(start.qpos[:, 2])
  held = np.asarray(run(start).qpos[:, 2])
  loose = copy.copy(worlds.model)
  loose.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
  worlds.mx = worlds.put(loose)
  fell = np.asarray(jax.jit(lambda d: jax.lax.fori_loop(
      0, 5, lambda _, x: worlds.step(geom_pos, x, ctrl), d))(worlds.fresh_data(stair)).qpos[:, 2])
  np.testing.assert_allclose(held, z0, atol=0.02)
  assert np.all(fell < z0 - 0.5 * 9.81 * 0.5 ** 2 * 0.9)  # 0.5 s of free fall.


@pytest.mark.slow
def test_preloaded_warp_modules_are_the_ones_the_first_step_then_loads(tmp_path):
  """`preload_warp_kernels` (`MJX_FLIPPER_WARP_PRELOAD=1` on a GPU; here on Warp's CPU device) builds
  MuJoCo Warp's modules into the kernel cache, so a later run's first step compiles none of
  them again (only the kernels MuJoCo Warp makes per model)."""
  import os
  import subprocess
  import sys
  preload = ("from mjx_flipper.io import cache; from mjx_flipper.physics import mjx_worlds; cache.enable_warp_cache(); "
             "mjx_worlds.preload_warp_kernels('cpu')")
  step = """
import jax, jax.numpy as jnp, warp
from mjx_flipper.physics import mjx_worlds
from mjx_flipper.core import randomize, spec, task
cfg = task.EnvConfig(state=spec.TINY)
worlds = mjx_worlds.Worlds(cfg, 2, impl="warp")
warp.config.log_level = warp.LOG_INFO
stair = randomize.sample_stairs(cfg, jax.random.PRNGKey(0), 2, jnp.zeros((), int))
geom_pos, ctrl = worlds.geom_pos(stair), worlds.flipper_ctrl(jnp.zeros(2), jnp.zeros(2))
jax.block_until_ready(jax.jit(lambda d: worlds.step(geom_pos, d, ctrl))(
    worlds.fresh_data(stair)).qpos)
"""
  env = {**os.environ, "MJX_FLIPPER_CACHE": str(tmp_path / "cache")}
  logs = []
  for script in (preload, step):
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         env=env, timeout=1200)
    assert res.returncode == 0, res.stderr[-2000:]
    logs.append(res.stdout + res.stderr)
  assert "preloading Warp kernels failed" not in logs[0], logs[0]
  loaded = [line for line in logs[1].splitlines() if "mujoco_warp._src." in line and " took " in line]
  assert len(loaded) >= 5, "the step loaded few MuJoCo Warp modules: the check checks little"
  assert not [line for line in loaded if "(compiled)" in line], loaded
