"""The crawler's physics (v4, `robot_v4`, the default robot), in C MuJoCo: belts that move at
their speed in every pose, a root that does not brake, friction that holds, a hull that
collides, the cited model's centre of mass, and what each pose climbs, from five starts and at
half the time step. Each check beside physics v3 (`robot.RobotConfig`), where the audit found
it wrong."""

import dataclasses
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

from mjx_flipper.core import reward, robot, robot_v4, world
from mjx_flipper.evaluation import capability
from mjx_flipper.physics import sim
from terrains import stairs

sys.path.insert(0, str(Path(__file__).parents[2] / "benchmarks"))
import physics_v4  # noqa: E402  (the measurements benchmarks/physics_v4.py records)

V4 = robot_v4.RobotConfigV4()


def _tipped(trace):
  """The task's own tip-over rule (reward.tipped) at any tick of a C trace."""
  return bool(np.any(reward.tipped(reward.RewardConfig(), trace.roll, trace.pitch)))


V3 = robot.RobotConfig()


def test_a_raised_flippers_root_does_not_touch_the_ground_under_the_track():
  # The flipper's root is inside the sprocket: at 45/45 no flipper surface meets the floor, so
  # none brakes the track (physics v3's flipper belt did: tens of N against the drive).
  assert physics_v4.flipper_ground_contacts(V4, (45, 45)) == (0, 0.0)
  contacts, worst = physics_v4.flipper_ground_contacts(V3, (45, 45))
  assert contacts > 0 and worst < -10.0


def test_flat_ground_speed_equals_the_command_in_every_pose():
  # Runs slide along themselves and pulleys spin, so every contact moves at belt speed
  # whatever the pose (v3: 45/45 9 % slow, a stance on the flipper tips 22 %).
  cfg = V4
  speeds = {pose: physics_v4.flat_speed(cfg, pose) for pose in physics_v4.ALL_POSES}
  assert all(abs(v - 0.3) <= 0.02 * 0.3 for v in speeds.values()), speeds
  assert physics_v4.flat_speed(V3, (45, 45)) < 0.3 * 0.95


def test_with_belts_stopped_the_robot_holds_on_a_slope_it_grips():
  # Rubber on concrete does not creep below its friction angle (atan 0.8 = 38.7 deg).
  cfg = V4
  assert physics_v4.creep(cfg, 30.0) <= 1.0
  assert physics_v4.creep(cfg, 30.0, (45, 45)) <= 1.0
  assert physics_v4.creep(cfg, 30.0, cross=True) <= 1.0
  assert physics_v4.creep(cfg, 38.0) <= 2.0  # Just under the friction angle: still no slide,
  assert physics_v4.creep(cfg, 40.0) > 100.0  # and past it the robot slides off.
  assert physics_v4.creep(V3, 30.0) > 2.0


def test_a_block_between_the_tracks_stops_the_hull():
  # 0.16 m tall, above the 0.119 m belly: the hull meets it and the robot goes no further
  # (the block starts 1.0 m ahead of the base, the hull's nose 0.185 m ahead of it).
  v4 = physics_v4.hull_block(V4)
  assert v4["hull_contacts"] > 0 and v4["advance"] < 1.0 - 0.15
  v3 = physics_v4.hull_block(V3)
  assert v3["hull_contacts"] == 0 and v3["advance"] > 1.5  # Through it.


def test_centre_of_mass_is_the_sum_of_the_cited_models_parts():
  cfg = V4
  m = world.build_model(world.WorldConfig(robot=V4))
  d = mujoco.MjData(m)
  d.qpos[:7] = [0, 0, 1, 1, 0, 0, 0]
  mujoco.mj_forward(m, d)
  base_pos = d.xpos[m.body(robot.BASE).id]
  parts = [(p[1], p[2][0], p[2][1] - robot_v4.CTU_AXLE_Z + cfg.axle_z) for p in
           robot_v4.PAYLOAD_PARTS]
  parts += [(cfg.track_mass, 0.0, cfg.axle_z)] * 2
  parts += [(cfg.flipper_mass, s * (cfg.axle_x + cfg.flipper_com), cfg.axle_z)
            for s in (1, 1, -1, -1)]
  mass = sum(p[0] for p in parts)
  com = np.array([sum(p[0] * p[1] for p in parts), sum(p[0] * p[2] for p in parts)]) / mass
  assert mass == pytest.approx(38.134)
  assert m.body_subtreemass[m.body(robot.BASE).id] == pytest.approx(mass)
  got = d.subtree_com[m.body(robot.BASE).id] - base_pos
  assert abs(got[0] - com[0]) < 0.005 and abs(got[2] - com[1]) < 0.005
  # 0.175 m above the ground at 0/0 and 0.029 m behind the axle midpoint.
  assert com[1] - cfg.axle_z + cfg.track_radius == pytest.approx(0.175, abs=0.003)
  assert com[0] == pytest.approx(-0.029, abs=0.002)


# Every physics claim below holds from the nominal start, from starts moved +-5 cm and yawed
# +-3 deg, and at half the time step: an outcome that flips there would be noise, not a
# property of the robot. (dx m, yaw deg, time step s)
OFFSETS = ((0.0, 0.0, 0.005), (0.05, 0.0, 0.005), (-0.05, 0.0, 0.005), (0.0, 3.0, 0.005),
           (0.0, -3.0, 0.005), (0.0, 0.0, 0.0025))


def _cfg(timestep: float) -> robot_v4.RobotConfigV4:
  return dataclasses.replace(V4, timestep=timestep)


def _outcomes(rise, controller_factory, offsets=OFFSETS):
  return [capability.single_step(rise, controller_factory(), x_offset=dx, yaw_deg=yaw,
                                 robot_cfg=_cfg(dt))["outcome"] for dx, yaw, dt in offsets]


def _descent(stair, front, rear, dx, yaw, dt):
  cs = sim.CpuSim(stair, world.WorldConfig(robot=_cfg(dt)), x_offset=dx, yaw=np.deg2rad(yaw))
  tr = cs.run(sim.fixed(front, rear), 20.0, stop=cs.reached_goal)
  return cs.reached_goal(cs.measurement()) and not _tipped(tr), tr


@pytest.mark.parametrize("seed", range(4))
def test_descends_random_stairs_up_to_45_deg_with_flat_flippers(seed):
  # The paper's rise and tread, with the rise capped where the slope stays <= 45 deg. Down
  # steeper stairs (0.27 / 0.18 m, 57 deg) every pose tips or not by 5 cm of start or 3 deg of
  # yaw (benchmarks/RESULTS.md, physics v4): no claim there.
  rng = np.random.default_rng(seed)
  tread = rng.uniform(*stairs.RANDOM_TREAD)
  rise = rng.uniform(0.0, min(0.3, tread * np.tan(np.deg2rad(45))))
  ok, tr = _descent(stairs.stairs(5, rise, tread, "descend"), 0, 0, 0.0, 0.0, 0.005)
  assert ok
  assert tr.pos[-1, 2] < 0.2 + 0.1  # On the floor, not on a landing.


def test_flat_flippers_do_not_climb_a_30cm_step():
  # Their tip pulleys drive a face they meet up it, but not past 0.26 m.
  assert "success" not in _outcomes(0.30, lambda: sim.fixed(0, 0))


def test_raised_front_flippers_climb_a_20cm_step():
  cs = sim.CpuSim(stairs.stairs(1, 0.20, 0.3), world.WorldConfig(robot=V4))
  z0 = cs.measurement().pos[2]
  cs.run(sim.fixed(40, 0), 40.0, stop=cs.reached_goal)
  assert cs.reached_goal(cs.measurement())
  assert cs.measurement().pos[2] - z0 == pytest.approx(0.20, abs=0.03)  # It rose by the step.
  assert _outcomes(0.20, lambda: sim.fixed(40, 0)) == ["success"] * len(OFFSETS)


def test_no_pose_climbs_a_60cm_wall():
  for front, rear in capability.POSES:
    outcomes = _outcomes(0.6, lambda: sim.fixed(front, rear), (OFFSETS[0], OFFSETS[3]))
    assert "success" not in outcomes, (front, rear)


@pytest.mark.slow
def test_no_sequence_beats_the_best_fixed_pose_on_a_single_step():
  """Highest step climbed from every start (every lower step too), 0.05-0.50 m: physics v3's
  0.10 m lead of the scripted front-up / rear-push sequence is gone. Raised front flippers
  with the rear ones pushing down (40/-40) climb 0.28-0.34 m at 1 cm, the sequence 0.30-0.31 m
  (benchmarks/RESULTS.md, physics v4): within 5 cm of each other, which 3 deg of yaw moves."""
  from multiprocessing import get_context
  rises = capability.RISES[:10]
  names = [capability.pose_name(f, r) for f, r in capability.POSES] + list(capability.SEQUENCES)
  jobs = [("v4", n if n != next(iter(capability.SEQUENCES)) else "seq", h, dx, yaw)
          for n in names for h in rises for dx, yaw, _ in OFFSETS[:5]]
  with get_context("spawn").Pool(2) as pool:
    rows = [{"pose": next(iter(capability.SEQUENCES)) if r[0] == "seq" else r[0],
             "rise": r[1], "outcome": r[2]}
            for r in pool.map(physics_v4.offset_run, jobs, chunksize=8)]
  robust = {}
  for n in names:
    best = 0.0
    for h in rises:
      if any(r["outcome"] != "success" for r in rows if r["pose"] == n and r["rise"] == h):
        break
      best = h
    robust[n] = best
  sequence = robust.pop(next(iter(capability.SEQUENCES)))
  best_fixed = max(robust.values())
  assert sequence <= best_fixed + 0.05 + 1e-9, (sequence, robust)
  assert robust["40/-40"] >= 0.25 - 1e-9 and sequence >= 0.25 - 1e-9, (sequence, robust)
  assert max(robust["40/0"], robust["20/0"], robust["0/0"]) <= 0.25 + 1e-9, robust
  assert robust["45/45"] < 0.15, robust


def test_45_deg_fails_the_single_step_preset_and_2cm_more():
  # The preset's rise is chosen as the paper chose it: a step the 45/45 robot cannot climb.
  for rise in (stairs.SINGLE_STEP_RISE, stairs.SINGLE_STEP_RISE + 0.02):
    assert "success" not in _outcomes(rise, lambda: sim.fixed(45, 45))
  # ... while the scripted sequence climbs it.
  assert _outcomes(stairs.SINGLE_STEP_RISE, capability.front_up_rear_push) == (
      ["success"] * len(OFFSETS))


def test_45_deg_fails_the_lidar_stair_as_in_the_paper():
  stair = stairs.stairs(7, 0.19, 0.25, n_boxes=7)  # The scanned stair's steps.
  for dx, yaw, dt in OFFSETS:
    cs = sim.CpuSim(stair, world.WorldConfig(robot=_cfg(dt)), x_offset=dx, yaw=np.deg2rad(yaw))
    cs.run(sim.fixed(45, 45), 40.0, stop=cs.reached_goal)
    assert not cs.reached_goal(cs.measurement())



def test_the_poses_that_climb_a_15cm_stair_of_seven_steps_fail_the_lidar_stair():
  # The LiDAR stair (0.19 m rises) lies past every fixed pose's limit on 7 steps of its tread:
  # none of the 25 climbs it, square or yawed 1 deg, at the robot's solve or a converged one,
  # while these three climb the same stair at 0.15 m, also yawed (at 0.17 m they climb only
  # square: a knife edge; experiments/results/2026-12-24_lidar-poses/).
  from mjx_flipper.evaluation import paper
  lidar = paper.lidar_stair("climb")
  easier = stairs.stairs(7, 0.15, 0.25)
  for front, rear in ((40, 0), (20, 0), (0, 0)):
    assert _passes(easier, front, rear), (front, rear)
    assert not _passes(lidar, front, rear), (front, rear)


BUILDING = [(r, t) for r in (0.14, 0.16, 0.18) for t in (0.26, 0.28, 0.30)]


def _passes(stair, front, rear) -> bool:
  cs = sim.CpuSim(stair, world.WorldConfig(robot=V4))
  tr = cs.run(sim.fixed(front, rear), 40.0, stop=cs.reached_goal)
  return cs.reached_goal(cs.measurement()) and not _tipped(tr)


def test_building_stairs_45_deg_descends_them_and_front_up_climbs_them():
  """Building-code stairs (rise 0.14-0.18 m, tread 0.26-0.30 m, 5 steps).

  Where physics departs from the paper (its fixed 45 deg robot climbed them): with both pairs
  raised 45 deg this robot has no rear support, rears on the first nosing and stands on its
  rear flippers; with the rear flippers flat it climbs them. The pose that climbs the highest
  single steps (40/-40, rear flippers pushing down) wedges on them: no fixed pose does both,
  which is what a flipper controller is for.
  """
  down = sum(_passes(stairs.stairs(5, r, t, "descend"), 45, 45) for r, t in BUILDING)
  assert down >= 8
  assert sum(_passes(stairs.stairs(5, r, t, "climb"), 40, 0) for r, t in BUILDING) >= 7
  assert sum(_passes(stairs.stairs(5, r, t, "climb"), 45, 45) for r, t in BUILDING) <= 1
  assert sum(_passes(stairs.stairs(5, r, t, "climb"), 40, -40) for r, t in BUILDING) <= 2


def test_every_colliding_pair_has_a_primitive_collider_under_warp():
  """The hull box against a terrain box is a primitive pair under MuJoCo Warp only with
  NATIVECCD off (Warp's default sends box pairs to its GJK / EPA), which a v4 world sets; C
  MuJoCo collides box pairs with that primitive anyway. Every other pair is one already."""
  pytest.importorskip("warp")
  from mujoco.mjx.third_party.mujoco_warp._src import collision_primitive, types

  m = world.build_model(world.WorldConfig(robot=V4, n_boxes=8))
  assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_NATIVECCD
  v3 = world.build_model(world.WorldConfig(robot=V3))
  assert not v3.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_NATIVECCD
  pairs = set()
  for i in range(m.ngeom):
    for j in range(i + 1, m.ngeom):
      touch = (m.geom_contype[i] & m.geom_conaffinity[j]) | (
          m.geom_contype[j] & m.geom_conaffinity[i])
      if touch and m.geom_bodyid[i] != m.geom_bodyid[j]:
        pairs.add(tuple(types.GeomType(t) for t in sorted((m.geom_type[i], m.geom_type[j]))))
  assert (types.GeomType.BOX, types.GeomType.BOX) in pairs
  assert pairs <= set(collision_primitive._PRIMITIVE_COLLISIONS), pairs


@pytest.mark.slow
def test_mjx_jax_drives_the_spinning_pulleys_as_c_does():
  # Standing on its four tip pulleys (-40/-40) the robot moves only by their spin, at 45/45 by
  # the main tracks and sprockets: MJX-JAX's belt shim (`surfacevel`) moves it at C's speed.
  import jax
  import jax.numpy as jnp
  from mujoco import mjx

  from mjx_flipper.physics import surfacevel
  for pose in ((-40, -40), (45, 45)):
    cs = physics_v4.preset_sim(V4, pose)
    m, d = cs.model, cs.data
    m.geom_surfacevel[cs.ids.track_geoms] = world.track_surfacevel(0.3, 0.0, V4)
    mx, dx = mjx.put_model(m), mjx.put_data(m, d)
    belts = jnp.asarray(m.geom_surfacevel)
    step = lambda _, y: surfacevel.step(mx, y, belts)
    second = jax.jit(lambda x: jax.lax.fori_loop(0, 200, step, x))  # 1 s of 5 ms steps.
    dx = second(dx)
    x0 = float(dx.qpos[0])
    v_mjx = float(second(dx).qpos[0]) - x0
    mujoco.mj_step(m, d, nstep=200)
    x0 = d.qpos[0]
    mujoco.mj_step(m, d, nstep=200)
    assert d.qpos[0] - x0 == pytest.approx(0.3, rel=0.02) and v_mjx == pytest.approx(0.3, rel=0.02)
