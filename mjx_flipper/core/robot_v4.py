"""Physics v4 of the crawler rescue robot: the robot every command builds (`world.DEFAULT_ROBOT`).

Built with `mujoco.MjSpec` so the very same model compiles for C MuJoCo and MJX. The robot is
the TRADR / NIFTi UGV (BlueBotics Absolem): its figures come from CTU's validated Gazebo model
(osrf/subt, submitted_models/ctu_cras_norlab_absolem_sensor_config_1: urdf/nifti_robot.xacro
and specifications.md), each named at its field in `RobotConfigV4` or in `PAYLOAD_PARTS`.

Design choices (measured on MuJoCo/MJX 3.17: tests/physics/test_physics.py, benchmarks/physics_v4.py and
the capability map in benchmarks/RESULTS.md):
  * Belts drive like belts, with no extra dofs (10 in all: free base + 4 flipper hinges): a
    straight run is a capsule whose surface slides along its axis (geom `surfacevel`, the
    mechanism of the paper's Webots Track node), a pulley a sphere whose surface spins about
    its axle at belt speed / radius. So wherever a belt touches, its surface moves at the belt's
    speed along the belt's path, whatever the robot's pitch or a flipper's angle (flat-ground
    speed equals the command in every pose), and a face a pulley meets is driven up.
  * Flippers taper as Absolem's do, from the sprocket's 0.089 m to the 0.029 m tip pulley: two
    runs tangent to both pulleys, whose root ends lie inside the sprocket. The root has one
    surface, the sprocket's, so a raised flipper cannot brake the track under the axle.
  * Mass where the cited model puts it: its six hull and payload parts, two tracks and four
    flippers (38.1 kg; COM 0.175 m up, 0.029 m behind the axle midpoint at 0/0).
  * The hull collides (one box, belly 0.119 m up), and only with the terrain (robot contype 2 /
    conaffinity 1, terrain 1 / 2): MJX-JAX has no broadphase, so every allowed pair costs.
    The robot's geoms outrank the terrain's (priority), so each contact has the robot's
    friction: 0.8 for rubber belts, 0.5 for the aluminium hull, on concrete.
  * Friction that holds: friction rows 20x stiffer than normal ones (`impratio`), so a robot
    with its belts stopped does not creep down a slope it grips (0.4 mm/s at 30 deg).
  * Flippers as strong and as fast as Absolem's (20 Nm, pi/4 rad/s): they support the robot
    but cannot lift it onto all four.
  * Newton solver iterated to convergence, implicitfast integrator, dt 5 ms: float32 MJX
    stays finite.
  * Flipper angle convention: 0 rad = flipper horizontal, positive = tip raised. The front hinge
    axis is -y and the rear +y so that the same sign raises both tips.

Names, sensors and servos are `robot`'s (physics v3, the earlier robot, on which results
before 2026-12-23 were measured).
"""

from __future__ import annotations

import dataclasses
import typing

import mujoco
import numpy as np

from mjx_flipper import DRIVE_SPEED
from mjx_flipper.core.robot import (
  BASE,
  FLIPPERS,
  FRONT_FLIPPERS,
  IMU_SITE,
  RANGEFINDERS,
  ROBOT_RANGES,
  ROBOT_CONAFFINITY,
  ROBOT_CONTYPE,
  ROBOT_PRIORITY,
  _rangefinder_frame,
  add_servos_and_sensors,
)

# Geoms whose surface moves: (name, left side?). A belt is its straight runs, which slide along
# themselves, and its pulleys, which spin: a main track is one capsule (both runs) and its two
# sprockets; a flipper's belt its lower and upper runs, tangent to the root pulley (the
# sprocket) and the tip pulley, and the tip pulley.
FLIPPER_RUNS = ("lower", "upper")
SPROCKETS = ("front", "rear")
TRACK_GEOMS = (
    ("track_l", True), ("track_r", False),
    *((f"sprocket_{end}_{side}", side == "l") for side in "lr" for end in SPROCKETS),
    *((f"{f}_{run}", f.endswith("l")) for f in FLIPPERS for run in FLIPPER_RUNS),
    *((f"{f}_tip", f.endswith("l")) for f in FLIPPERS),
)
TRACK_GEOM_NAMES = tuple(g[0] for g in TRACK_GEOMS)


# Absolem's hull and payload, from CTU's model (nifti_robot.xacro, sensor config 1): each part's
# mass (kg), the centre of its inertial origin in that model's base_link (x from the axle
# midpoint, forward; z from base_link, whose axles are 0.01855 m up and the ground 0.0705 m
# down) and the size (m, x y z) of its primitive collision box, which carries the mass as a
# uniform solid (the model's own inertia tensors are MeshLab's unit-density values, 5-15x
# smaller than any solid of the part's size and mass). The antenna's and the omnicam's
# collision cylinders (r 0.008 x 0.381 m, r 0.068 x 0.137 m) are the boxes around them: MJX's
# rangefinders treat any cylinder in a model wrongly (a miss reads -1 or 1e12 by the path).
# The laser's frame is turned pi about x (its joint), so its -0.04 m origin lies above its
# mount. The parts' lateral offsets (the robot's COM 4.5 mm to the right) are left out: the
# tracks are identical and the load split would move by 2 %.
PAYLOAD_PARTS = (
    # name, mass, (x, z) in base_link, box size
    ("body", 16.0, (-0.034, 0.142), (0.50017, 0.24093, 0.139)),
    ("battery", 2.7, (-0.2836, 0.0722 + 0.041), (0.145, 0.135, 0.082)),
    ("top_box", 0.24, (-0.379 + 0.4977 - 0.071, 0.185 + 0.041), (0.2, 0.133, 0.0625)),
    ("antenna", 0.56, (-0.372 - 0.022, 0.1551 + 0.02917), (0.016, 0.016, 0.38107)),
    ("laser", 1.1, (0.2502, 0.1407 + 0.04), (0.1159, 0.16826, 0.1159)),
    ("omnicam", 2.414, (-0.379 + 0.4977 - 0.071 + 0.0023, 0.185 + 0.1292), (0.136, 0.136, 0.137)),
)
CTU_AXLE_Z = 0.01855  # The axles' height in CTU's base_link (its track wheels' joint origin).


@dataclasses.dataclass(frozen=True)
class RobotConfigV4:
  """Dimensions, masses and gains of the crawler (SI units), after the TRADR / NIFTi UGV
  (BlueBotics Absolem; CTU's Gazebo model, osrf/subt submitted_models/
  ctu_cras_norlab_absolem_sensor_config_1: urdf/nifti_robot.xacro and specifications.md)."""

  # The sensor frame: the tracks' overall length (0.50 m axle spacing plus a track radius at
  # each end), 0.30 m between the side sensors, 0.14 m tall; the rangefinders sit on it.
  chassis_length: float = 0.678
  chassis_width: float = 0.30
  chassis_height: float = 0.14
  # Absolem's axles sit 0.0995 m under its body's centre (ground clearance 0.119 m).
  axle_below_hull: float = 0.10
  # The hull's collision box: CTU's body box (0.50017 x 0.24093 x 0.139 m, from 0.372 m
  # behind the axle midpoint) with its nose (to 0.185 m ahead of it) at the body's width.
  hull_rear: float = 0.372
  hull_front: float = 0.185
  hull_width: float = 0.24093
  hull_height: float = 0.139
  track_y: float = 0.1985  # Absolem: main track centres 0.397 m apart.
  flipper_y: float = 0.272  # Absolem: 0.594 m over the 0.05 m wide flippers.
  track_radius: float = 0.089  # Absolem's track wheel radius (also the axle height).
  track_mass: float = 6.06  # Absolem: 6.06 kg per main track (motors and sprockets in it).
  flipper_length: float = 0.33  # Absolem: axle to tip pulley.
  # Absolem's flipper pulleys taper from the track wheel's 0.089 m at the axle to 0.029 m at
  # the tip (CTU's model: five wheels, radius 0.029 + 0.060 (4 - i) / 4).
  flipper_tip_radius: float = 0.029
  flipper_mass: float = 0.75  # Absolem: 0.75 kg per flipper,
  flipper_com: float = 0.08  # its inertial origin 0.08 m from the axle (CTU's model).
  # Rubber belt on concrete slides at 0.6-0.85 (static ~1.0); Absolem's model uses 0.7, CTU's
  # MARV 0.8 along the belt. At 1.0 with an uncapped belt the robot climbed faces by friction.
  friction: float = 0.8
  hull_friction: float = 0.5  # The hull: aluminium on concrete, ~0.5.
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
  # Friction rows 20x stiffer than the normal ones (MuJoCo's `impratio`; pyramidal cones, as
  # MJX-JAX's belt shim needs): MuJoCo's soft friction is a viscous regulariser, so a robot
  # with its belts stopped creeps downhill where rubber on concrete holds. Creep on a 30 deg
  # slope: 4.7 mm/s at 1, 0.87 at 10, 0.60 at 20, 0.42 at 50; the smallest of those with
  # margin under 1 mm/s (benchmarks/RESULTS.md, tests/physics/test_robot.py).
  impratio: float = 20.0
  # MuJoCo needs impratio >= 1; past 100 the friction rows dominate the solve.
  RANGES: typing.ClassVar[dict] = {**ROBOT_RANGES, "impratio": (1.0, 100.0, "MuJoCo's impratio")}

  @property
  def axle_x(self) -> float:
    """Distance of the flipper axles (the main tracks' sprockets) from the base centre."""
    return self.chassis_length / 2 - self.track_radius

  @property
  def axle_z(self) -> float:
    """Height of the track axles in the base frame."""
    return -self.axle_below_hull


def track_surfacevel(speed_left: float, speed_right: float,
                     cfg: RobotConfigV4 = RobotConfigV4()) -> np.ndarray:
  """`geom_surfacevel` rows (len(TRACK_GEOMS), 6) for belt speeds of the two sides (m/s).

  Belt runs are capsules along their local z, which points at the robot's front (main tracks)
  or at the flipper tip (flipper runs). Driving forward, a flipper's lower run moves backwards
  and its upper run forwards, each along its own axis; a main track's capsule moves backwards
  all round (its upper half touches nothing but an overhang). A pulley (sprocket, tip) spins
  about its axle (local y) at speed / radius, so wherever it touches, its surface moves at
  the belt's speed along the belt's path round it, whatever the robot's pitch or the
  flipper's angle: a face it meets is driven, as a real belt round a pulley drives it.
  """
  rows = np.zeros((len(TRACK_GEOMS), 6))
  for i, (name, left) in enumerate(TRACK_GEOMS):
    v = speed_left if left else speed_right
    if name.endswith("_tip") or name.startswith("sprocket"):
      radius = cfg.flipper_tip_radius if name.endswith("_tip") else cfg.track_radius
      rows[i, 4] = v / radius  # Bottom point: omega x (0, 0, -r) = -v x.
      continue
    backwards = -v if name.startswith((*FRONT_FLIPPERS, "track")) else v
    rows[i, 2] = -backwards if name.endswith("_upper") else backwards
  return rows


def _about_y(angle: float) -> list[float]:
  """Quaternion turning local z to (sin angle, 0, cos angle): a capsule's axis in the x-z plane.
  Not `fromto`: its local z points from `to` to `from`, which made a first model drive in
  reverse."""
  return [np.cos(angle / 2), 0.0, np.sin(angle / 2), 0.0]


_Z_FORWARD = _about_y(np.pi / 2)


# m: a belt's runs end this far short of a pulley's centre, so that a pulley tilted off the
# ground is the only surface touching there (dips of 0.6 mm at a sprocket, 1.8 mm at a tip).
PULLEY_SETBACK = 0.01


def flipper_runs(cfg: RobotConfigV4) -> dict[str, tuple[np.ndarray, float, float]]:
  """The straight runs of a front flipper's belt, in its frame (x to the tip, z up at 0 deg).

  The belt wraps the root pulley (the track wheel's radius r1, at the axle) and the tip pulley
  (r2, `flipper_length` out); each run is a capsule of radius r2 along the pulleys' outer
  common tangent, so its surface is that tangent and its root end lies inside the root pulley,
  which the main track's end cap already is (at the same place in the side view): the root
  has one surface, the track's, and a raised flipper does not drive the ground under the axle.
  The runs stop `PULLEY_SETBACK` short of the tip, where the tip pulley (a sphere that spins,
  `add_robot`) is the only surface a lowered flipper stands on.

  Returns {run: (centre (x, z), half length, axis angle from x, + towards +z)}.
  """
  r1, r2, length = cfg.track_radius, cfg.flipper_tip_radius, cfg.flipper_length
  phi = np.arcsin((r1 - r2) / length)  # The runs close in on the tip at +-phi.
  run_length = np.sqrt(length**2 - (r1 - r2)**2) - PULLEY_SETBACK
  runs = {}
  for run, side in (("lower", -1.0), ("upper", 1.0)):
    normal = np.array([np.sin(phi), side * np.cos(phi)])  # Outward, at both tangent points.
    direction = np.array([np.cos(phi), -side * np.sin(phi)])
    root_end = (r1 - r2) * normal
    runs[run] = (root_end + direction * run_length / 2, run_length / 2, -side * phi)
  return runs




def _add_collider(body, friction: float, **kw):
  body.add_geom(contype=ROBOT_CONTYPE, conaffinity=ROBOT_CONAFFINITY, condim=3,
                priority=ROBOT_PRIORITY, friction=[friction, 0.005, 0.0001], **kw)


def payload_com(cfg: RobotConfigV4 = RobotConfigV4()) -> tuple[float, np.ndarray]:
  """Mass (kg) and centre of mass (x, z in the base frame, m) of `PAYLOAD_PARTS`: the sum the
  compiled model must reproduce."""
  masses = np.array([p[1] for p in PAYLOAD_PARTS])
  pos = np.array([_payload_pos(p[2], cfg) for p in PAYLOAD_PARTS])
  return float(masses.sum()), masses @ pos / masses.sum()


def _payload_pos(ctu_xz, cfg: RobotConfigV4) -> np.ndarray:
  return np.array([ctu_xz[0], ctu_xz[1] - CTU_AXLE_Z + cfg.axle_z])


def add_robot(spec: mujoco.MjSpec, cfg: RobotConfigV4, speed: float = DRIVE_SPEED) -> None:
  """Adds the crawler to `spec` (base at the world origin), belts running at `speed` m/s."""
  base = spec.worldbody.add_body(name=BASE, pos=[0, 0, 0])
  base.add_freejoint(name=BASE)
  hull_x = (cfg.hull_front - cfg.hull_rear) / 2
  hull_size = [(cfg.hull_front + cfg.hull_rear) / 2, cfg.hull_width / 2, cfg.hull_height / 2]
  _add_collider(base, cfg.hull_friction, name="hull", type=mujoco.mjtGeom.mjGEOM_BOX,
                size=hull_size, pos=[hull_x, 0, 0], mass=0.0, rgba=[0.8, 0.45, 0.1, 1])
  # Each payload part's mass as a uniform solid of its shape (not colliding): the compiler
  # sums the base's centre of mass and inertia from them (checked against `payload_com`).
  for name, mass, ctu_xz, size in PAYLOAD_PARTS:
    x, z = _payload_pos(ctu_xz, cfg)
    base.add_geom(name=f"mass_{name}", type=mujoco.mjtGeom.mjGEOM_BOX,
                  size=[v / 2 for v in size], pos=[x, 0, z], mass=mass, contype=0,
                  conaffinity=0, group=3)
  base.add_site(name=IMU_SITE, pos=[0, 0, 0])
  for name, side, sign, tilt in RANGEFINDERS:
    pos, quat = _rangefinder_frame(side, sign, tilt, cfg)
    base.add_site(name=name, pos=pos, quat=quat, size=[0.01, 0, 0])

  for side, y in (("l", cfg.track_y), ("r", -cfg.track_y)):
    _add_collider(base, cfg.friction, name=f"track_{side}",
                  type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                  size=[cfg.track_radius, cfg.axle_x - PULLEY_SETBACK, 0],
                  pos=[0, y, cfg.axle_z], quat=_Z_FORWARD, mass=cfg.track_mass,
                  rgba=[0.15, 0.15, 0.15, 1])
    for end, x in zip(SPROCKETS, (cfg.axle_x, -cfg.axle_x)):
      _add_collider(base, cfg.friction, name=f"sprocket_{end}_{side}",
                    type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[cfg.track_radius, 0, 0],
                    pos=[x, y, cfg.axle_z], mass=0.0, rgba=[0.15, 0.15, 0.15, 1])

  lo, hi = np.deg2rad(cfg.flipper_range_deg)
  runs = flipper_runs(cfg)
  # The flipper's own inertia: a uniform box of its length, width and mean height about its
  # centre of mass (CTU's model gives the MeshLab tensor once per pulley).
  mean_height = cfg.track_radius + cfg.flipper_tip_radius
  box = np.array([cfg.flipper_length, 0.05, mean_height])
  inertia = cfg.flipper_mass / 12 * np.array(
      [box[1]**2 + box[2]**2, box[0]**2 + box[2]**2, box[0]**2 + box[1]**2])
  for name in FLIPPERS:
    front = name in FRONT_FLIPPERS
    y = cfg.flipper_y if name.endswith("l") else -cfg.flipper_y
    sign = 1.0 if front else -1.0
    flipper = base.add_body(name=name, pos=[sign * cfg.axle_x, y, cfg.axle_z])
    flipper.explicitinertial = True
    flipper.mass = cfg.flipper_mass
    flipper.ipos = [sign * cfg.flipper_com, 0, 0]
    flipper.inertia = inertia
    flipper.add_joint(
        name=name, type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, -sign, 0], range=[lo, hi],
        limited=mujoco.mjtLimited.mjLIMITED_TRUE, armature=0.05, damping=cfg.flipper_damping)
    for run, ((cx, cz), half, angle) in runs.items():
      # Mirrored for a rear flipper, whose tip is at -x; local z points at the tip.
      axis_angle = np.pi / 2 - angle if front else -(np.pi / 2 - angle)
      _add_collider(flipper, cfg.friction, name=f"{name}_{run}",
                    type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[cfg.flipper_tip_radius, half, 0],
                    pos=[sign * cx, 0, cz], quat=_about_y(axis_angle), mass=0.0,
                    rgba=[0.15, 0.15, 0.15, 1])
    _add_collider(flipper, cfg.friction, name=f"{name}_tip",
                  type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[cfg.flipper_tip_radius, 0, 0],
                  pos=[sign * cfg.flipper_length, 0, 0], mass=0.0, rgba=[0.15, 0.15, 0.15, 1])

  sv = track_surfacevel(speed, speed, cfg)
  for row, name in zip(sv, TRACK_GEOM_NAMES):
    spec.geom(name).surfacevel = row

  add_servos_and_sensors(spec, cfg)
