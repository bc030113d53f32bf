"""The crawler rescue robot: chassis, two main tracks, four flippers, sensors.

Built with `mujoco.MjSpec` so the very same model compiles for C MuJoCo and MJX.

Design choices (measured on MuJoCo/MJX 3.17, see tests/test_robot.py):
  * Tracks are rows of sphere rollers on hinge joints, each driven by a velocity actuator whose
    gear is the roller radius, so a control value is a track surface speed in m/s. Spheres
    collide with boxes and planes in MJX (cylinders do not) and are the cheapest such geom.
  * Only rollers collide, and only with the terrain (robot contype 2 / conaffinity 1, terrain
    1 / 2): MJX has no broadphase, so every allowed pair costs every step. The chassis and the
    flipper plates are visual only.
  * Newton solver, implicitfast integrator and dt 5 ms: float32 MJX stays finite, and the velocity
    actuators (kv 400) are integrated implicitly so they are stable at this step.
  * Flipper angle convention: 0 rad = flipper horizontal, positive = tip raised. The front hinge
    axis is -y and the rear +y so that the same sign raises both tips.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

# Names looked up once by `RobotIds`.
BASE = "base"
IMU_SITE = "imu"
FLIPPERS = ("flipper_fl", "flipper_fr", "flipper_rl", "flipper_rr")
FRONT_FLIPPERS = FLIPPERS[:2]
REAR_FLIPPERS = FLIPPERS[2:]
# Rangefinders: name, site position in the base frame (m), direction (pitch of the ray, deg;
# + is up), which way the ray points ("front" = +x, "left" = +y, "right" = -y).
RANGEFINDERS = (
    ("rf_front_left_h", "front", +1, 0.0),
    ("rf_front_left_up", "front", +1, 15.0),
    ("rf_front_left_down", "front", +1, -30.0),
    ("rf_front_right_h", "front", -1, 0.0),
    ("rf_front_right_up", "front", -1, 15.0),
    ("rf_front_right_down", "front", -1, -30.0),
    ("rf_left_h", "left", +1, 0.0),
    ("rf_left_up", "left", +1, 15.0),
    ("rf_left_down", "left", +1, -30.0),
    ("rf_right_h", "right", -1, 0.0),
    ("rf_right_up", "right", -1, 15.0),
    ("rf_right_down", "right", -1, -30.0),
)
RANGEFINDER_NAMES = tuple(r[0] for r in RANGEFINDERS)
# Index groups into the rangefinder block of sensordata.
HORIZONTAL_RANGEFINDERS = tuple(i for i, r in enumerate(RANGEFINDERS) if r[3] == 0.0)
TILTED_RANGEFINDERS = tuple(i for i, r in enumerate(RANGEFINDERS) if r[3] != 0.0)

ROBOT_CONTYPE, ROBOT_CONAFFINITY = 2, 1
TERRAIN_CONTYPE, TERRAIN_CONAFFINITY = 1, 2


@dataclasses.dataclass(frozen=True)
class RobotConfig:
  """Dimensions, masses and gains of the crawler (SI units)."""

  chassis_length: float = 0.65
  chassis_width: float = 0.30  # Between the tracks; with tracks and flippers ~0.52 m overall.
  chassis_height: float = 0.16
  chassis_mass: float = 26.0  # kg; with rollers and flippers the robot weighs ~31 kg.
  track_y: float = 0.19  # Lateral offset of the main-track rollers.
  flipper_y: float = 0.26  # Flippers run outside the main tracks.
  roller_radius: float = 0.06
  rollers_per_track: int = 9
  flipper_length: float = 0.35
  rollers_per_flipper: int = 5
  flipper_tip_radius: float = 0.04
  roller_mass: float = 0.15
  bumper_radius: float = 0.04
  flipper_mass: float = 1.0
  # Rubber track on stair nosings grips more than rubber on a flat floor; sphere rollers also
  # have notches between them that a continuous track does not. With 1.2-1.5 no fixed flipper
  # pair climbed a 0.15/0.20 m stair; with 2.0 the robot climbs up to about 40 deg.
  friction: float = 2.0
  # Stiff, strong track drive: at a nosing two or three rollers per side carry the robot, and a
  # soft servo (kv 400, 120 N) let it bounce in place below the nosing.
  drive_kv: float = 2000.0  # N per (m/s) of surface-speed error; integrated implicitly.
  drive_force: float = 400.0  # N of traction per roller at most.
  flipper_kp: float = 1500.0  # Nm/rad.
  # Enough for two flippers to lift the robot (33 kg at 0.35 m is ~115 Nm), not to launch it:
  # at 400 Nm a -40/-40 action threw the robot into the air.
  flipper_torque: float = 150.0  # Nm at most per flipper.
  flipper_damping: float = 100.0  # Nm s/rad: caps the flipper speed near 1.5 rad/s.
  flipper_range_deg: tuple[float, float] = (-70.0, 90.0)
  timestep: float = 0.005
  # 4/4 gave 119 of 120 fixed-flipper stair outcomes of 6/6 and is faster. Faster settings
  # change the robot: with 2/2 the scripted operator no longer climbs the single step, and the
  # CG solver at 4/4 changed 9 of 120 outcomes (benchmarks/RESULTS.md).
  solver_iterations: int = 4
  ls_iterations: int = 4


def roller_is_left(name: str) -> bool:
  """Whether a roller (by name) drives the robot's left (+y) track."""
  return name.startswith("roller_l") or name.startswith(("flipper_fl_", "flipper_rl_"))


def _rangefinder_frame(side: str, lateral_sign: int, tilt_deg: float, cfg: RobotConfig):
  """Position and quaternion of a rangefinder site; the ray is the site's +z axis."""
  tilt = np.deg2rad(tilt_deg)
  if side == "front":
    pos = [cfg.chassis_length / 2, 0.09 * lateral_sign, cfg.chassis_height / 2]
    direction = np.array([np.cos(tilt), 0.0, np.sin(tilt)])
  else:
    pos = [0.0, (cfg.chassis_width / 2) * lateral_sign, cfg.chassis_height / 2]
    direction = np.array([0.0, lateral_sign * np.cos(tilt), np.sin(tilt)])
  quat = np.zeros(4)
  mujoco.mju_quatZ2Vec(quat, direction)
  return pos, quat


def _add_roller(body, name: str, pos, radius: float, cfg: RobotConfig):
  roller = body.add_body(name=name, pos=pos)
  roller.add_joint(name=name, type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 1, 0], armature=0.005)
  roller.add_geom(
      type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[radius, 0, 0], mass=cfg.roller_mass,
      contype=ROBOT_CONTYPE, conaffinity=ROBOT_CONAFFINITY, condim=3,
      friction=[cfg.friction, 0.005, 0.0001], rgba=[0.15, 0.15, 0.15, 1])
  return roller


def add_robot(spec: mujoco.MjSpec, cfg: RobotConfig) -> list[str]:
  """Adds the crawler to `spec` (base at the world origin) and returns its roller names."""
  base = spec.worldbody.add_body(name=BASE, pos=[0, 0, 0])
  base.add_freejoint(name=BASE)
  half_l, half_w, half_h = cfg.chassis_length / 2, cfg.chassis_width / 2, cfg.chassis_height / 2
  base.add_geom(
      type=mujoco.mjtGeom.mjGEOM_BOX, size=[half_l, half_w, half_h], mass=cfg.chassis_mass,
      contype=0, conaffinity=0, rgba=[0.8, 0.45, 0.1, 1])
  base.add_site(name=IMU_SITE, pos=[0, 0, 0])
  # Bumpers on the chassis' four top corners: without them a chassis that pitches past the
  # stair slope sinks into the steps and somersaults. Spheres are the cheap MJX collision.
  for x in (half_l, -half_l):
    for y in (half_w, -half_w):
      base.add_geom(
          type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[cfg.bumper_radius, 0, 0], mass=0.0,
          pos=[x, y, half_h - cfg.bumper_radius], contype=ROBOT_CONTYPE,
          conaffinity=ROBOT_CONAFFINITY, condim=3, friction=[0.6, 0.005, 0.0001],
          rgba=[0.8, 0.45, 0.1, 1])
  for name, side, sign, tilt in RANGEFINDERS:
    pos, quat = _rangefinder_frame(side, sign, tilt, cfg)
    base.add_site(name=name, pos=pos, quat=quat, size=[0.01, 0, 0])

  rollers = []
  roller_z = -half_h + 0.02
  axle_x = half_l - cfg.roller_radius
  for side, y in (("l", cfg.track_y), ("r", -cfg.track_y)):
    for i, x in enumerate(np.linspace(-axle_x, axle_x, cfg.rollers_per_track)):
      name = f"roller_{side}{i}"
      _add_roller(base, name, [x, y, roller_z], cfg.roller_radius, cfg)
      rollers.append(name)

  lo, hi = np.deg2rad(cfg.flipper_range_deg)
  for name in FLIPPERS:
    front = name in FRONT_FLIPPERS
    y = cfg.flipper_y if name.endswith("l") else -cfg.flipper_y
    sign = 1.0 if front else -1.0
    flipper = base.add_body(name=name, pos=[sign * axle_x, y, roller_z])
    flipper.add_joint(
        name=name, type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, -sign, 0], range=[lo, hi],
        limited=mujoco.mjtLimited.mjLIMITED_TRUE, armature=0.05, damping=cfg.flipper_damping)
    tip = sign * cfg.flipper_length
    flipper.add_geom(
        type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=[0, 0, 0, tip, 0, 0], size=[0.025, 0, 0],
        mass=cfg.flipper_mass, contype=0, conaffinity=0, rgba=[0.3, 0.3, 0.35, 1])
    radii = np.linspace(cfg.roller_radius, cfg.flipper_tip_radius, cfg.rollers_per_flipper)
    xs = np.linspace(0.0, tip, cfg.rollers_per_flipper)
    for i, (x, r) in enumerate(zip(xs, radii)):
      if i == 0:
        continue  # The axle roller coincides with the main track's end roller.
      rname = f"{name}_roller{i}"
      _add_roller(flipper, rname, [x, 0, 0], float(r), cfg)
      rollers.append(rname)

  for name in rollers:
    radius = spec.body(name).geoms[0].size[0]
    act = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
    act.set_to_velocity(kv=cfg.drive_kv)
    act.gear[0] = radius  # ctrl is a surface speed in m/s.
    act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
    act.forcerange = [-cfg.drive_force, cfg.drive_force]
  for name in FLIPPERS:
    act = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
    act.set_to_position(kp=cfg.flipper_kp, dampratio=1.0)
    act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
    act.forcerange = [-cfg.flipper_torque, cfg.flipper_torque]
    act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
    act.ctrlrange = [lo, hi]

  for name in RANGEFINDER_NAMES:
    rf = spec.add_sensor(name=name, type=mujoco.mjtSensor.mjSENS_RANGEFINDER,
                         objtype=mujoco.mjtObj.mjOBJ_SITE, objname=name)
    rf.intprm[0] = 1  # Output the distance only (what the XML default gives).
  spec.add_sensor(name="imu_quat", type=mujoco.mjtSensor.mjSENS_FRAMEQUAT,
                  objtype=mujoco.mjtObj.mjOBJ_SITE, objname=IMU_SITE)
  spec.add_sensor(name="gps", type=mujoco.mjtSensor.mjSENS_FRAMEPOS,
                  objtype=mujoco.mjtObj.mjOBJ_SITE, objname=IMU_SITE)
  for name in FLIPPERS:
    spec.add_sensor(name=f"{name}_angle", type=mujoco.mjtSensor.mjSENS_JOINTPOS,
                    objtype=mujoco.mjtObj.mjOBJ_JOINT, objname=name)
  return rollers
