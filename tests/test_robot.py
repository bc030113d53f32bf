"""The crawler drives, climbs and descends in C MuJoCo; MJX agrees; sensors read true."""

from pathlib import Path

import numpy as np
import pytest

from mjx_flipper import capability, reward, robot, sim, world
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


@pytest.mark.parametrize("seed", range(4))
def test_descends_random_stairs_without_tipping(seed):
  # Flat flippers (a long footprint). Stairs steeper than ~58 deg (rise 0.3 / tread
  # 0.15 is 63 deg) exceed the 68 deg pitch limit with every fixed pair we tried, so the range
  # is the paper's rise and tread with rise capped where the slope stays <= 58 deg.
  rng = np.random.default_rng(seed)
  tread = rng.uniform(*stairs.RANDOM_TREAD)
  rise = rng.uniform(0.0, min(0.3, tread * np.tan(np.deg2rad(58))))
  stair = stairs.stairs(5, rise, tread, "descend")
  cs = sim.CpuSim(stair)
  tr = cs.run(sim.fixed(0, 0), 20.0, stop=cs.reached_goal)
  assert cs.reached_goal(cs.measurement())
  assert not _tipped(tr)
  assert tr.pos[-1, 2] < 0.2 + 0.1  # On the floor, not on a landing.


# Every physics claim below holds from the nominal start and from starts moved +-5 cm and
# yawed +-3 deg: an outcome that flips there would be noise, not a property of the robot.
OFFSETS = ((0.0, 0.0), (0.05, 0.0), (-0.05, 0.0), (0.0, 3.0), (0.0, -3.0))


def _outcomes(rise, controller_factory, offsets=OFFSETS):
  return [capability.single_step(rise, controller_factory(), x_offset=dx, yaw_deg=yaw)["outcome"]
          for dx, yaw in offsets]


def test_flat_flippers_do_not_climb_a_20cm_step():
  # The belt's end is square to the face: no drive up it (the Webots Track rule), and the
  # 0.089 m sprockets are far below the edge.
  assert "success" not in _outcomes(0.20, lambda: sim.fixed(0, 0))


def test_raised_front_flippers_climb_a_25cm_step():
  cs = sim.CpuSim(stairs.stairs(1, 0.25, 0.3))
  z0 = cs.measurement().pos[2]
  cs.run(sim.fixed(40, 0), 40.0, stop=cs.reached_goal)
  assert cs.reached_goal(cs.measurement())
  assert cs.measurement().pos[2] - z0 == pytest.approx(0.25, abs=0.03)  # It rose by the step.
  assert _outcomes(0.25, lambda: sim.fixed(40, 0)) == ["success"] * len(OFFSETS)


def test_no_pose_climbs_a_60cm_wall():
  for front, rear in capability.POSES:
    outcomes = _outcomes(0.6, lambda: sim.fixed(front, rear), (OFFSETS[0], OFFSETS[3]))
    assert "success" not in outcomes, (front, rear)


@pytest.mark.slow
def test_the_scripted_sequence_climbs_8cm_higher_than_any_fixed_pose():
  from multiprocessing import get_context
  rises = capability.RISES[:10]  # 0.05-0.50 m single steps.
  names = [capability.pose_name(f, r) for f, r in capability.POSES] + list(capability.SEQUENCES)
  jobs = [(n, h, dx, yaw, robot.RobotConfig().friction) for n in names for h in rises
          for dx, yaw in OFFSETS]
  with get_context("spawn").Pool(2) as pool:
    rows = pool.map(capability.pose_run, jobs, chunksize=8)
  # Highest step climbed from every start, with every lower step climbed too.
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
  assert sequence >= best_fixed + 0.08 - 1e-9, (sequence, best_fixed, robust)
  assert robust["0/0"] < 0.1 and robust["45/45"] < 0.2


def test_45_deg_fails_the_single_step_preset_and_2cm_more():
  # The preset's rise is chosen as the paper chose it: a step the 45/45 robot cannot climb.
  for rise in (stairs.SINGLE_STEP_RISE, stairs.SINGLE_STEP_RISE + 0.02):
    assert "success" not in _outcomes(rise, lambda: sim.fixed(45, 45))
  # ... while the scripted sequence climbs it.
  assert _outcomes(stairs.SINGLE_STEP_RISE, capability.front_up_rear_push) == (
      ["success"] * len(OFFSETS))


def test_45_deg_fails_the_lidar_stair_as_in_the_paper():
  stair = stairs.stairs(7, 0.19, 0.25, n_boxes=7)  # The scanned stair's steps.
  for dx, yaw in OFFSETS:
    cs = sim.CpuSim(stair, x_offset=dx, yaw=np.deg2rad(yaw))
    cs.run(sim.fixed(45, 45), 40.0, stop=cs.reached_goal)
    assert not cs.reached_goal(cs.measurement())


BUILDING = [(r, t) for r in (0.14, 0.16, 0.18) for t in (0.26, 0.28, 0.30)]


def _passes(stair, front, rear) -> bool:
  cs = sim.CpuSim(stair)
  tr = cs.run(sim.fixed(front, rear), 40.0, stop=cs.reached_goal)
  return cs.reached_goal(cs.measurement()) and not _tipped(tr)


def test_building_stairs_45_deg_descends_them_and_front_up_climbs_them():
  """Building-code stairs (rise 0.14-0.18 m, tread 0.26-0.30 m, 5 steps).

  Where physics departs from the paper (its fixed 45 deg robot climbed them): with both pairs
  raised 45 deg this robot has no rear support, rears on the first nosing and stands on its
  rear flippers (checked by contact dumps); with the rear flippers flat it climbs every one.
  """
  down = sum(_passes(stairs.stairs(5, r, t, "descend"), 45, 45) for r, t in BUILDING)
  assert down >= 8
  assert sum(_passes(stairs.stairs(5, r, t, "climb"), 40, 0) for r, t in BUILDING) >= 8
  assert sum(_passes(stairs.stairs(5, r, t, "climb"), 45, 45) for r, t in BUILDING) <= 1


def test_outcomes_do_not_depend_on_solver_noise():
  # 40 (stair, pose) pairs: the default Newton settings against 50 iterations at 1e-10
  # (benchmarks/solver_outcomes.py, which also tries other caps).
  import dataclasses
  import sys
  sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
  import solver_outcomes
  pairs = solver_outcomes.forty_pairs()
  assert len(pairs) == 40
  converged = dataclasses.replace(robot.RobotConfig(), **solver_outcomes.CONVERGED)
  default = [solver_outcomes.outcome(s, p, robot.RobotConfig()) for s, p in pairs]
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
