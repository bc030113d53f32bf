"""The crawler (physics v4, the default robot) drives, turns and senses in C MuJoCo; its
solver settings do not decide outcomes. What it climbs: tests/physics/test_physics.py."""

from pathlib import Path

import numpy as np
import pytest

from mjx_flipper.core import robot, world
from mjx_flipper.physics import sim
from terrains import stairs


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
  # About a point near the base: the COM sits 0.029 m behind the axle midpoint and the rear
  # tracks carry more of the load, so the base circles ~7 cm from where it turns.
  assert np.linalg.norm(tr.pos[-1, :2] - tr.pos[0, :2]) < 0.10


def test_outcomes_do_not_depend_on_solver_noise():
  # 40 (stair, pose) pairs: the default Newton settings against 50 iterations at 1e-10
  # (benchmarks/solver_outcomes.py, which also tries other caps).
  import dataclasses
  import sys
  sys.path.insert(0, str(Path(__file__).parents[2] / "benchmarks"))
  import solver_outcomes
  pairs = solver_outcomes.forty_pairs()
  assert len(pairs) == 40
  converged = dataclasses.replace(world.DEFAULT_ROBOT, **solver_outcomes.CONVERGED)
  default = [solver_outcomes.outcome(s, p, world.DEFAULT_ROBOT) for s, p in pairs]
  agree = sum(a == solver_outcomes.outcome(s, p, converged) for a, (s, p) in zip(default, pairs))
  assert agree >= 0.95 * len(pairs)
  assert len(set(default)) > 1  # Passes and failures both: the check can tell them apart.


def test_flippers_cannot_lift_the_robot_onto_all_four_and_turn_at_absolems_speed():
  # Absolem's flippers (20 Nm, pi/4 rad/s): -40/-40 on flat ground cannot raise the main
  # tracks off it (each flipper would need ~22 Nm at that lever).
  cs = sim.CpuSim(stairs.stairs(1, 0.0, 0.3))
  z0 = cs.measurement().pos[2]
  cs.run(lambda t, m: sim.Command(-40, -40, speed=0.0), 4.0)
  assert cs.measurement().pos[2] - z0 < 0.05
  assert np.all(np.rad2deg(cs.data.qpos[7:11]) > -30)  # Stalled against the ground.
  # Raised in the air, a flipper turns 0 -> 40 deg at most at pi/4 rad/s: 0.9 s at least.
  cs = sim.CpuSim(stairs.stairs(1, 0.0, 0.3))
  tr_angles = []
  cs.run(lambda t, m: (tr_angles.append(m.flippers[0]), sim.Command(40, 0, speed=0.0))[1], 3.0)
  reached = np.flatnonzero(np.asarray(tr_angles) > 38.0)
  assert reached.size and 0.85 <= reached[0] * 0.1 <= 2.0, tr_angles[:25]


def test_front_rangefinders_read_the_distance_to_a_step():
  stair = stairs.stairs(1, 0.6, 0.3)  # A wall-like step at x = 0.
  cs = sim.CpuSim(stair)
  meas = cs.measurement()
  front_x = meas.pos[0] + world.DEFAULT_ROBOT.chassis_length / 2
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


@pytest.mark.parametrize("roll_rate, pitch_rate", [(0.4, 0.0), (0.0, 0.4), (-0.3, 0.2)])
def test_the_gyro_reads_how_fast_roll_and_pitch_change(roll_rate, pitch_rate):
  """The IMU gyro's rates (deg/s) are the rates of the measured roll and pitch: integrating the
  base's own angular velocity for a short time moves roll and pitch by rate * dt."""
  import mujoco
  cs = sim.CpuSim(stairs.stairs(1, 0.0, 0.3))
  m, d = cs.model, cs.data
  d.qvel[:] = 0.0
  # Pitch (nose up > 0) is minus the turn about the body's +y (it lowers the nose).
  d.qvel[3:6] = [roll_rate, -pitch_rate, 0.0]
  mujoco.mj_forward(m, d)
  before = cs.measurement()
  np.testing.assert_allclose(before.rates, np.rad2deg([roll_rate, pitch_rate]), atol=1e-4)
  dt = 1e-3
  qpos = d.qpos.copy()
  mujoco.mj_integratePos(m, qpos, d.qvel, dt)
  d.qpos[:] = qpos
  mujoco.mj_forward(m, d)
  after = cs.measurement()
  moved = np.array([after.roll - before.roll, after.pitch - before.pitch]) / dt
  np.testing.assert_allclose(moved, before.rates, rtol=0.02, atol=0.05)
