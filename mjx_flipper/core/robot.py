"""The crawler rescue robot: chassis, two main tracks, four flippers, sensors.

Built with `mujoco.MjSpec` so the very same model compiles for C MuJoCo and MJX. The robot is
the TRADR / NIFTi UGV (BlueBotics Absolem, ~35 kg): its figures come from CTU's validated
Gazebo model (osrf/subt, submitted_models/ctu_cras_norlab_absolem_sensor_config_1:
urdf/nifti_robot.xacro and specifications.md), each named at its field in `RobotConfig`.

Design choices (physics v3; measured on MuJoCo/MJX 3.17, see tests/physics/test_robot.py and the
capability map in benchmarks/RESULTS.md):
  * Belts drive like belts: each straight run (main tracks, flippers) is ONE capsule whose
    surface moves along its axis (geom `surfacevel`, the mechanism of the paper's Webots Track
    node). A contact under the belt is driven in full, one square to it (a face met by the
    belt's rounded end) not at all, as in Webots; the flat robot cannot climb a face by
    friction. No extra dofs: 10 in all (free base + 4 flipper hinges).
  * The flipper belt has the main track's radius, so the two meet flush at the axle: a thinner
    belt left the track's end cap proud of it, and a nosing sliding down a raised flipper
    lodged there (raised flippers then stalled on 0.10 m steps).
  * Only belts and four hull bumpers collide, and only with the terrain (robot contype 2 /
    conaffinity 1, terrain 1 / 2): MJX-JAX has no broadphase, so every allowed pair costs.
    The robot's geoms outrank the terrain's (priority), so each contact has the belt's
    friction, 0.8: rubber sliding on concrete.
  * Flippers as strong and as fast as Absolem's (20 Nm, pi/4 rad/s): they support the robot
    but cannot lift it onto all four, and a scripted climb cannot jack it up a wall.
  * Newton solver iterated to convergence (outcomes equal at 10 and 50 iterations),
    implicitfast integrator, dt 5 ms: float32 MJX stays finite.
  * Flipper angle convention: 0 rad = flipper horizontal, positive = tip raised. The front hinge
    axis is -y and the rear +y so that the same sign raises both tips.

This is physics v3, the earlier robot (`world.WorldConfig(robot=RobotConfig())`): `robot_v4`,
physics v4, is the default (the cited model's centre of mass, tapered flippers with spinning
pulleys, a hull that collides and friction that holds).
"""

from __future__ import annotations

import dataclasses
import typing

import mujoco
import numpy as np

from mjx_flipper import DRIVE_SPEED

# Names looked up once by `RobotIds`.
BASE = "base"
IMU_SITE = "imu"
FLIPPERS = ("flipper_fl", "flipper_fr", "flipper_rl", "flipper_rr")
FRONT_FLIPPERS = FLIPPERS[:2]
REAR_FLIPPERS = FLIPPERS[2:]
# Geoms whose surface moves: (name, left side?). Their surface velocity is set by `track_surfacevel`.
TRACK_GEOMS = (
    ("track_l", True), ("track_r", False),
    *((f"{f}_belt", f.endswith("l")) for f in FLIPPERS),
)
TRACK_GEOM_NAMES = tuple(g[0] for g in TRACK_GEOMS)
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
# The horizontal rays: their own distance bins in a state spec (`spec.StateSpec`).
HORIZONTAL_RANGEFINDERS = tuple(i for i, r in enumerate(RANGEFINDERS) if r[3] == 0.0)

ROBOT_CONTYPE, ROBOT_CONAFFINITY = 2, 1
TERRAIN_CONTYPE, TERRAIN_CONAFFINITY = 1, 2


# What config.json and the Gym env accept for a robot (`io.schema`): (lowest, highest, why).
# Wide enough for any crawler from a 5 kg throwable to a 500 kg EOD robot on ground from ice
# to rubber on rough concrete; outside them MuJoCo steps into NaN or hangs, or it is no robot.
_SIZE = (0.01, 3.0, "m: a crawler's part, from a 1 cm pulley to a 3 m hull")
ROBOT_RANGES: dict[str, tuple[float, float, str]] = {
    **{f: _SIZE for f in ("chassis_length", "chassis_width", "chassis_height", "hull_rear",
                          "hull_front", "hull_width", "hull_height", "track_y", "flipper_y",
                          "track_radius", "flipper_length", "flipper_tip_radius",
                          "flipper_radius", "bumper_radius")},
    "axle_below_hull": (0.0, 1.0, "m: the axles at or under the hull's centre"),
    "chassis_com_z": (-1.0, 1.0, "m from the hull's centre"),
    "flipper_com": (0.0, 3.0, "m from the axle, along the flipper"),
    "chassis_mass": (0.5, 500.0, "kg: a throwable crawler's hull to an EOD robot's"),
    "track_mass": (0.05, 200.0, "kg per main track"),
    "flipper_mass": (0.01, 50.0, "kg per flipper"),
    # Ice on steel ~0.05; rubber on rough concrete up to ~1.2, on grip tape ~2.
    "friction": (0.05, 2.0, "Coulomb friction of a belt on a surface"),
    "hull_friction": (0.05, 2.0, "Coulomb friction of the hull on a surface"),
    "flipper_kp": (1.0, 1e6, "Nm/rad: a position servo's stiffness"),
    "flipper_torque": (0.1, 5000.0, "Nm: a flipper motor's torque limit"),
    "flipper_damping": (0.01, 1e5, "Nm s/rad"),
    "flipper_range_deg": (-180.0, 180.0, "deg: a joint limit"),
    # MuJoCo's default step is 2 ms; past 20 ms its contacts and the stiff servo diverge.
    "timestep": (1e-4, 0.02, "s: a physics step MuJoCo keeps stable"),
    "solver_iterations": (1, 1000, "Newton iterations"),
    "ls_iterations": (1, 1000, "line-search iterations"),
    "solver_tolerance": (0.0, 1e-3, "MuJoCo's solver tolerance"),
}


@dataclasses.dataclass(frozen=True)
class RobotConfig:
  """Dimensions, masses and gains of the crawler (SI units), after the TRADR / NIFTi UGV
  (BlueBotics Absolem; CTU's Gazebo model, osrf/subt submitted_models/
  ctu_cras_norlab_absolem_sensor_config_1: urdf/nifti_robot.xacro and specifications.md)."""

  # Hull: the 0.50 m axle spacing plus a track radius at each end; 0.30 m between the tracks
  # (Absolem: track centres 0.397 m apart, tracks 0.097 m wide); 0.14 m tall (body 0.139 m).
  chassis_length: float = 0.678
  chassis_width: float = 0.30
  chassis_height: float = 0.14
  # Absolem's axles sit 0.0995 m under its body's centre (ground clearance 0.12 m).
  axle_below_hull: float = 0.10
  # Absolem: ~35 kg in all (its model's parts: body 16, battery 2.7, sensors 4.3, tracks
  # 2 x 6.06, flippers 4 x 0.75 kg): 20 kg of hull and payload, 12 kg of tracks, 3 of flippers.
  chassis_mass: float = 20.0
  # Its body's centre of mass is 0.024 m above the body's centre, the battery below it, the
  # sensor mast above: at the hull's centre, 0.19 m above the ground (0.15 m for the robot).
  chassis_com_z: float = 0.0
  track_y: float = 0.1985  # Absolem: main track centres 0.397 m apart.
  flipper_y: float = 0.272  # Absolem: 0.594 m over the 0.05 m wide flippers.
  track_radius: float = 0.089  # Absolem's track wheel radius (also the axle height).
  track_mass: float = 6.0  # Absolem: 6.06 kg per main track (motors and sprockets in it).
  flipper_length: float = 0.33  # Absolem: axle to tip pulley.
  # Absolem's flipper pulleys taper from the track wheel's 0.089 m at the axle to 0.029 m at
  # the tip; one capsule of the axle's radius keeps the belt flush with the main track where
  # they meet (a thinner belt left a notch there that stalled raised flippers on low steps).
  flipper_radius: float = 0.089
  bumper_radius: float = 0.04
  flipper_mass: float = 0.75  # Absolem: 0.75 kg per flipper.
  # Rubber belt on concrete slides at 0.6-0.85 (static ~1.0); Absolem's model uses 0.7, CTU's
  # MARV 0.8 along the belt. At 1.0 with an uncapped belt the robot climbed faces by friction.
  friction: float = 0.8
  hull_friction: float = 0.5  # The hull's bumpers: aluminium on concrete, ~0.5.
  flipper_kp: float = 1500.0  # Nm/rad: a stiff position servo, limited by the two below.
  # Absolem's flipper effort limit (its model's joint effort 20 Nm): enough to support the
  # robot on its flippers, not to lift it onto all four (4 x 86 N at 0.25 m is 22 Nm each).
  flipper_torque: float = 20.0
  # Absolem's flippers turn at pi/4 rad/s at most: 20 Nm / 25.5 Nm s/rad.
  flipper_damping: float = 25.5
  flipper_range_deg: tuple[float, float] = (-70.0, 90.0)
  timestep: float = 0.005
  # Newton to convergence: the outcomes at 10 iterations equal those at 50 with tolerance
  # 1e-10 on 40 of 40 (stair, pose) pairs (also at 6 and 5; at 4: 37 of 40;
  # benchmarks/solver_outcomes.py, tests/physics/test_robot.py); a world's step takes 1.4 iterations
  # on average, so the cap costs only where contacts change, except that a GPU batch waits
  # for its slowest world (8 of 32,768 on an H200: benchmarks/profile_step.py
  # --solver-iterations); a cap of 6 or 5 saves only 4-9 % there (benchmarks/RESULTS.md).
  solver_iterations: int = 10
  ls_iterations: int = 10
  solver_tolerance: float = 1e-8  # MuJoCo's default.
  RANGES: typing.ClassVar[dict] = ROBOT_RANGES

  @property
  def axle_x(self) -> float:
    """Distance of the flipper axles (the main tracks' sprockets) from the base centre."""
    return self.chassis_length / 2 - self.track_radius

  @property
  def axle_z(self) -> float:
    """Height of the track axles in the base frame."""
    return -self.axle_below_hull


def track_surfacevel(speed_left: float, speed_right: float,
                     cfg: RobotConfig = RobotConfig()) -> np.ndarray:
  """`geom_surfacevel` rows (len(TRACK_GEOMS), 6) for belt speeds of the two sides (m/s).

  Belts (capsules along their local z, which points at the robot's front or at the flipper
  tip) move their surface backwards along their axis, their rounded ends included.
  """
  rows = np.zeros((len(TRACK_GEOMS), 6))
  for i, (name, left) in enumerate(TRACK_GEOMS):
    v = speed_left if left else speed_right
    if name.startswith(FRONT_FLIPPERS) or name.startswith("track"):
      rows[i, 2] = -v  # Local z points forward (to the tip): the surface runs back.
    else:
      rows[i, 2] = v  # Rear flippers: local z points back, to the tip.
  return rows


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


# Capsule axes: local z along +x (forward) or -x (backward). Not `fromto`: its local z points
# from `to` to `from`, which made a first model drive in reverse.
_Z_FORWARD = [np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0]
_Z_BACKWARD = [np.cos(np.pi / 4), 0.0, -np.sin(np.pi / 4), 0.0]


# The robot's geoms outrank the terrain's (priority 1 against 0): a contact takes the robot's
# friction, which is the pair's (rubber belt or aluminium hull on concrete). Without it MuJoCo
# takes the larger of the two, the terrain's default 1.0, whatever the belt's value.
ROBOT_PRIORITY = 1


def _add_track_geom(body, name: str, cfg: RobotConfig, **kw):
  body.add_geom(name=name, contype=ROBOT_CONTYPE, conaffinity=ROBOT_CONAFFINITY, condim=3,
                priority=ROBOT_PRIORITY, friction=[cfg.friction, 0.005, 0.0001],
                rgba=[0.15, 0.15, 0.15, 1], **kw)


def add_robot(spec: mujoco.MjSpec, cfg: RobotConfig, speed: float = DRIVE_SPEED) -> None:
  """Adds the crawler to `spec` (base at the world origin), belts running at `speed` m/s."""
  base = spec.worldbody.add_body(name=BASE, pos=[0, 0, 0])
  base.add_freejoint(name=BASE)
  half_l, half_w, half_h = cfg.chassis_length / 2, cfg.chassis_width / 2, cfg.chassis_height / 2
  base.add_geom(
      type=mujoco.mjtGeom.mjGEOM_BOX, size=[half_l, half_w, half_h], mass=0.0,
      contype=0, conaffinity=0, rgba=[0.8, 0.45, 0.1, 1])
  # The chassis' mass as a flat slab low in the hull (see the module docstring).
  base.add_geom(
      type=mujoco.mjtGeom.mjGEOM_BOX, size=[half_l, half_w, 0.03], pos=[0, 0, cfg.chassis_com_z],
      mass=cfg.chassis_mass, contype=0, conaffinity=0, group=3)
  base.add_site(name=IMU_SITE, pos=[0, 0, 0])
  # Bumpers on the chassis' four top corners: without them a chassis that pitches past the
  # stair slope sinks into the steps and somersaults. Spheres are the cheap MJX collision.
  for x in (half_l, -half_l):
    for y in (half_w, -half_w):
      base.add_geom(
          type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[cfg.bumper_radius, 0, 0], mass=0.0,
          pos=[x, y, half_h - cfg.bumper_radius], contype=ROBOT_CONTYPE,
          conaffinity=ROBOT_CONAFFINITY, condim=3, priority=ROBOT_PRIORITY,
          friction=[cfg.hull_friction, 0.005, 0.0001],
          rgba=[0.8, 0.45, 0.1, 1])
  for name, side, sign, tilt in RANGEFINDERS:
    pos, quat = _rangefinder_frame(side, sign, tilt, cfg)
    base.add_site(name=name, pos=pos, quat=quat, size=[0.01, 0, 0])

  for name, y in (("track_l", cfg.track_y), ("track_r", -cfg.track_y)):
    _add_track_geom(base, name, cfg, type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                    size=[cfg.track_radius, cfg.axle_x, 0], pos=[0, y, cfg.axle_z],
                    quat=_Z_FORWARD, mass=cfg.track_mass)

  lo, hi = np.deg2rad(cfg.flipper_range_deg)
  for name in FLIPPERS:
    front = name in FRONT_FLIPPERS
    y = cfg.flipper_y if name.endswith("l") else -cfg.flipper_y
    sign = 1.0 if front else -1.0
    flipper = base.add_body(name=name, pos=[sign * cfg.axle_x, y, cfg.axle_z])
    flipper.add_joint(
        name=name, type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, -sign, 0], range=[lo, hi],
        limited=mujoco.mjtLimited.mjLIMITED_TRUE, armature=0.05, damping=cfg.flipper_damping)
    half = cfg.flipper_length / 2
    _add_track_geom(flipper, f"{name}_belt", cfg, type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                    size=[cfg.flipper_radius, half, 0], pos=[sign * half, 0, 0],
                    quat=_Z_FORWARD if front else _Z_BACKWARD, mass=cfg.flipper_mass)

  sv = track_surfacevel(speed, speed, cfg)
  for row, name in zip(sv, TRACK_GEOM_NAMES):
    spec.geom(name).surfacevel = row

  add_servos_and_sensors(spec, cfg)


def add_servos_and_sensors(spec: mujoco.MjSpec, cfg) -> None:
  """The flipper servos and every sensor, on a robot whose bodies and sites `spec` holds."""
  lo, hi = np.deg2rad(cfg.flipper_range_deg)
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
  # The IMU's rate gyro (the body's angular velocity in its own frame), which a real IMU reads
  # beside its attitude; a sensor only, it changes no dynamics.
  spec.add_sensor(name="imu_gyro", type=mujoco.mjtSensor.mjSENS_GYRO,
                  objtype=mujoco.mjtObj.mjOBJ_SITE, objname=IMU_SITE)
