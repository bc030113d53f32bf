"""The crawler rescue robot: chassis, two main tracks, four flippers, sensors.

Built with `mujoco.MjSpec` so the very same model compiles for C MuJoCo and MJX.

Design choices (measured on MuJoCo/MJX 3.17, see tests/test_robot.py):
  * Tracks are continuous belts by surface velocity (geom `surfacevel`), the mechanism of the
    paper's simulator (Webots' Track node sets a surface velocity on the track's contacts): each
    straight run is ONE capsule fixed to the chassis or to a flipper whose surface moves along
    its axis, and each flipper tip carries a sphere whose surface turns about the tip axle, so a
    nosing touching the tip is driven the way a belt wrapping a sprocket drives it (a capsule's
    rounded end alone drives at v sin(angle), zero at the very front). No extra dofs: 10 in all
    (free base + 4 flipper hinges), against 44 for the sphere-roller tracks this replaces.
  * Only track geoms and four bumpers collide, and only with the terrain (robot contype 2 /
    conaffinity 1, terrain 1 / 2): MJX-JAX has no broadphase, so every allowed pair costs.
  * Most of the chassis mass sits at axle height (batteries and motors low in the hull, as real
    crawlers are built): with the mass at the hull's centre, fixed 45/45 flippers reared at every
    nosing of a 0.16/0.28 m building stair and fell back, which the paper's fixed robot did not.
  * Friction 1.0, rubber on concrete: 2.0 with continuous tracks climbed 59 deg stairs, which no
    real crawler of this size does.
  * Newton solver, implicitfast integrator and dt 5 ms: float32 MJX stays finite.
  * Flipper angle convention: 0 rad = flipper horizontal, positive = tip raised. The front hinge
    axis is -y and the rear +y so that the same sign raises both tips.
"""

from __future__ import annotations

import dataclasses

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
    *((f"{f}_tip", f.endswith("l")) for f in FLIPPERS),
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
  chassis_mass: float = 28.0  # kg; with tracks and flippers the robot weighs ~33 kg.
  # Height of the chassis' centre of mass above the hull's centre: at the track axles.
  chassis_com_z: float = -0.06
  track_y: float = 0.19  # Lateral offset of the main tracks.
  flipper_y: float = 0.26  # Flippers run outside the main tracks.
  track_radius: float = 0.06  # Main track: half its height, the sprockets' radius.
  track_mass: float = 1.0  # Per main track.
  flipper_length: float = 0.35
  flipper_radius: float = 0.045  # Flipper belt.
  flipper_tip_radius: float = 0.05  # Tip sprocket; just proud of the belt so it meets nosings.
  bumper_radius: float = 0.04
  flipper_mass: float = 1.0
  friction: float = 1.0  # Rubber track on concrete.
  flipper_kp: float = 1500.0  # Nm/rad.
  # Enough for two flippers to lift the robot (33 kg at 0.35 m is ~115 Nm), not to launch it:
  # at 400 Nm a -40/-40 action threw the robot into the air.
  flipper_torque: float = 150.0  # Nm at most per flipper.
  flipper_damping: float = 100.0  # Nm s/rad: caps the flipper speed near 1.5 rad/s.
  flipper_range_deg: tuple[float, float] = (-70.0, 90.0)
  timestep: float = 0.005
  # Newton 4/4 (sphere-roller robot: 119 of 120 fixed-flipper stair outcomes of 6/6).
  solver_iterations: int = 4
  ls_iterations: int = 4

  @property
  def axle_x(self) -> float:
    """Distance of the flipper axles (the main tracks' sprockets) from the base centre."""
    return self.chassis_length / 2 - self.track_radius

  @property
  def axle_z(self) -> float:
    """Height of the track axles in the base frame."""
    return -self.chassis_height / 2 + 0.02


def track_surfacevel(speed_left: float, speed_right: float,
                     cfg: RobotConfig = RobotConfig()) -> np.ndarray:
  """`geom_surfacevel` rows (len(TRACK_GEOMS), 6) for belt speeds of the two sides (m/s).

  Belts (capsules along their local z, which points at the robot's front or at the flipper
  tip) move their surface backwards; tip sprockets turn about their local y, which is the
  robot's +y, at speed / radius, so their front moves down and their rear up, as a belt does.
  """
  rows = np.zeros((len(TRACK_GEOMS), 6))
  for i, (name, left) in enumerate(TRACK_GEOMS):
    v = speed_left if left else speed_right
    if name.endswith("_tip"):
      rows[i, 4] = v / cfg.flipper_tip_radius
    elif name.startswith(FRONT_FLIPPERS) or name.startswith("track"):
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


def _add_track_geom(body, name: str, cfg: RobotConfig, **kw):
  body.add_geom(name=name, contype=ROBOT_CONTYPE, conaffinity=ROBOT_CONAFFINITY, condim=3,
                friction=[cfg.friction, 0.005, 0.0001], rgba=[0.15, 0.15, 0.15, 1], **kw)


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
          conaffinity=ROBOT_CONAFFINITY, condim=3, friction=[0.6, 0.005, 0.0001],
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
    _add_track_geom(flipper, f"{name}_tip", cfg, type=mujoco.mjtGeom.mjGEOM_SPHERE,
                    size=[cfg.flipper_tip_radius, 0, 0], pos=[sign * cfg.flipper_length, 0, 0],
                    mass=0.0)

  sv = track_surfacevel(speed, speed, cfg)
  for row, name in zip(sv, TRACK_GEOM_NAMES):
    spec.geom(name).surfacevel = row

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
