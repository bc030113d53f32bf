"""The crawler drives, climbs and descends in C MuJoCo; MJX agrees; sensors read true."""

import numpy as np
import pytest

from mjx_flipper import reward, robot, sim, world
from terrains import stairs


def _tipped(trace):
  """The task's own tip-over rule (reward.tipped) at any tick of a C trace."""
  return bool(np.any(reward.tipped(reward.RewardConfig(), trace.roll, trace.pitch)))


def test_continuous_tracks_add_no_dofs():
  m = world.build_model()
  assert m.nv == 10  # Free base (6) + four flipper hinges; the sphere-roller robot had 44.
  assert m.nu == 4  # Flipper servos only: the belts are surface velocities.
  ids = world.Ids.of(m)
  assert np.count_nonzero(np.abs(m.geom_surfacevel[ids.track_geoms]).sum(-1)) == len(ids.track_geoms)


def test_drives_straight_at_commanded_speed_on_flat_ground():
  cs = sim.CpuSim(stairs.stairs(1, 0.0, 0.3))
  tr = cs.run(sim.fixed(0, 0, speed=0.3), 6.0)
  speed = (tr.pos[-1, 0] - tr.pos[10, 0]) / (tr.t[-1] - tr.t[10])
  assert speed == pytest.approx(0.3, rel=0.05)
  assert abs(tr.pos[-1, 1]) < 0.02
  back = sim.CpuSim(stairs.stairs(1, 0.0, 0.3))
  tr = back.run(sim.fixed(0, 0, speed=-0.2), 4.0)
  assert (tr.pos[-1, 0] - tr.pos[10, 0]) / (tr.t[-1] - tr.t[10]) == pytest.approx(-0.2, rel=0.05)


def test_turns_in_place():
  cs = sim.CpuSim(stairs.stairs(1, 0.0, 0.3))
  tr = cs.run(lambda t, meas: sim.Command(0, 0, speed=0.0, yaw_rate=0.5), 4.0)
  assert tr.yaw[-1] > 30.0  # Left turn; skid steering slips, so less than the 115 deg asked.
  assert np.linalg.norm(tr.pos[-1, :2] - tr.pos[0, :2]) < 0.05


def test_climbs_a_10cm_step_with_flippers_at_45_deg():
  cs = sim.CpuSim(stairs.stairs(1, 0.10, 0.3))
  z0 = cs.measurement().pos[2]
  tr = cs.run(sim.fixed(45, 45), 10.0)
  assert tr.pos[-1, 0] > 0.5
  assert tr.pos[-1, 2] - z0 == pytest.approx(0.10, abs=0.02)  # The base rose by the step.
  assert not _tipped(tr)


@pytest.mark.parametrize("seed", range(4))
def test_descends_random_stairs_without_tipping(seed):
  # Front flippers reaching down (-40 deg). Stairs steeper than ~58 deg (rise 0.3 / tread
  # 0.15 is 63 deg) exceed the 68 deg pitch limit with every fixed pair we tried, so the range
  # is the paper's rise and tread with rise capped where the slope stays <= 58 deg.
  rng = np.random.default_rng(seed)
  tread = rng.uniform(*stairs.RANDOM_TREAD)
  rise = rng.uniform(0.0, min(0.3, tread * np.tan(np.deg2rad(58))))
  stair = stairs.stairs(5, rise, tread, "descend")
  cs = sim.CpuSim(stair)
  tr = cs.run(sim.fixed(-40, 0), 20.0, stop=cs.reached_goal)
  assert cs.reached_goal(cs.measurement())
  assert not _tipped(tr)
  assert tr.pos[-1, 2] < 0.2 + 0.1  # On the floor, not on a landing.


def _scripted_single_step(t, meas):
  x = meas.pos[0]
  if x < -0.4:
    return sim.Command(40, 0)  # Front up onto the step.
  if x < 0.45:
    return sim.Command(0, -40)  # Rear pushes the back up.
  return sim.Command(0, 0)


def test_single_step_preset_fixed_fails_scripted_climbs():
  stair = stairs.preset("single-step")
  fixed = sim.CpuSim(stair)
  tr = fixed.run(sim.fixed(45, 45), 14.0)
  assert not (tr.pos[-1, 0] > 0.45 and tr.pos[-1, 2] > stair.rise + 0.05 and not _tipped(tr))
  scripted = sim.CpuSim(stair)
  z0 = scripted.measurement().pos[2]
  tr = scripted.run(_scripted_single_step, 14.0)
  assert tr.pos[-1, 0] > 0.45
  assert tr.pos[-1, 2] - z0 == pytest.approx(stair.rise, abs=0.03)
  assert not _tipped(tr)


@pytest.mark.parametrize("direction", ["climb", "descend"])
def test_fixed_45_deg_climbs_and_descends_the_building_stair(direction):
  stair = stairs.preset("multi-step", direction)  # 5 x 0.16 / 0.28 m.
  cs = sim.CpuSim(stair)
  z0 = cs.measurement().pos[2]
  tr = cs.run(sim.fixed(45, 45), 30.0, stop=cs.reached_goal)
  assert cs.reached_goal(cs.measurement())
  sign = 1 if direction == "climb" else -1
  total = stairs.MULTI_STEP["n_steps"] * stairs.MULTI_STEP["rise"]
  assert tr.pos[-1, 2] - z0 == pytest.approx(sign * total, abs=0.03)
  assert not _tipped(tr)


def test_fixed_45_deg_fails_the_lidar_stair_as_in_the_paper():
  stair = stairs.stairs(7, 0.19, 0.25, n_boxes=7)  # The scanned stair's steps.
  cs = sim.CpuSim(stair)
  cs.run(sim.fixed(45, 45), 40.0, stop=cs.reached_goal)
  assert not cs.reached_goal(cs.measurement())


def test_front_rangefinders_read_the_distance_to_a_step():
  stair = stairs.stairs(1, 0.6, 0.3)  # A wall-like step at x = 0.
  cs = sim.CpuSim(stair)
  meas = cs.measurement()
  front_x = meas.pos[0] + robot.RobotConfig().chassis_length / 2
  ranges = dict(zip(robot.RANGEFINDER_NAMES, meas.ranges))
  assert ranges["rf_front_left_h"] == pytest.approx(0.0 - front_x, abs=0.01)
  assert ranges["rf_front_right_h"] == pytest.approx(0.0 - front_x, abs=0.01)
  # The 30 deg down ray from the site height h hits the floor at h / sin(30 deg).
  h = cs.data.site_xpos[cs.model.site("rf_front_left_down").id][2]
  assert ranges["rf_front_left_down"] == pytest.approx(h / np.sin(np.deg2rad(30)), abs=0.01)
  assert np.isinf(ranges["rf_left_h"])  # Nothing beside the robot: "far".


def test_every_stair_compiles_to_the_same_structure():
  cfg = world.WorldConfig()
  a = world.compile_with_stair(cfg, stairs.stairs(5, 0.05, 0.15, "climb"))
  b = world.compile_with_stair(cfg, stairs.stairs(5, 0.3, 0.2, "descend"))
  c = world.compile_with_stair(cfg, stairs.preset("single-step"))
  assert a.ngeom == b.ngeom == c.ngeom
  assert a.nbody == b.nbody and a.nu == b.nu and a.nsensordata == b.nsensordata
  assert not np.allclose(a.geom_pos, b.geom_pos)
