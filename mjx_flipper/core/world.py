"""A robot on a stair: the one MuJoCo model that C MuJoCo and MJX both step.

The terrain is a floor plane plus `n_boxes` boxes (`terrains.stairs`, `terrains.shapes`); a
terrain is put into MJX by writing the boxes' `geom_pos` / `geom_quat` per env
(`randomize.terrain_of`), never by recompiling; C MuJoCo compiles one model per terrain
(`compile_with_stair`).
"""

from __future__ import annotations

import copy
import dataclasses
import functools

import mujoco
import numpy as np

from mjx_flipper.core import robot, robot_v4
from terrains import stairs as stairs_lib

START_GAP = 0.5  # m (+ a track radius) from the chassis front to the first step edge at reset.
GOAL_MARGIN = 0.7  # m the base must pass the last step edge: the whole robot is then past it.


def goal_x(last_edge):
  """The base x (m) past which an episode has reached its goal, for a stair whose last step
  edge is at `last_edge` (NumPy or JAX)."""
  return last_edge + GOAL_MARGIN


def box_name(i: int) -> str:
  return f"stair_box{i}"


# Physics v4 (`robot_v4`: the cited model's COM, tapered flippers, a colliding hull) is the
# robot every command builds; physics v3 (`robot.RobotConfig()`) stays for earlier results.
DEFAULT_ROBOT = robot_v4.RobotConfigV4()


def robot_model(cfg):
  """The module that builds a robot config's crawler: `robot_v4` (physics v4, the default) or
  `robot` (physics v3)."""
  return robot_v4 if isinstance(cfg, robot_v4.RobotConfigV4) else robot


@dataclasses.dataclass(frozen=True)
class WorldConfig:
  robot: robot.RobotConfig | robot_v4.RobotConfigV4 = DEFAULT_ROBOT
  n_boxes: int = stairs_lib.RANDOM_STEPS
  max_contact_points: int = 64  # MJX only: the 64 deepest contacts (identical results, faster).


def build_spec(cfg: WorldConfig) -> mujoco.MjSpec:
  spec = mujoco.MjSpec()
  spec.modelname = "mjx_flipper"
  spec.compiler.degree = False  # Every angle in this code is in radians.
  rc = cfg.robot
  spec.option.timestep = rc.timestep
  spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
  spec.option.solver = mujoco.mjtSolver.mjSOL_NEWTON
  spec.option.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL  # Elliptic cones were 6x slower in MJX.
  spec.option.iterations = rc.solver_iterations
  spec.option.ls_iterations = rc.ls_iterations
  spec.option.tolerance = rc.solver_tolerance
  spec.option.impratio = getattr(rc, "impratio", 1.0)  # Physics v3 kept MuJoCo's default.
  if robot_model(rc) is robot_v4:
    # The hull box meets terrain boxes: without NATIVECCD MuJoCo Warp collides box pairs with
    # its port of C MuJoCo's box-box primitive (C uses that one anyway), not its GJK / EPA.
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_NATIVECCD
  # MJX rangefinders crash on a model without any material; this one also colours the stairs.
  spec.add_material(name="stair", rgba=[0.6, 0.6, 0.65, 1])
  spec.add_material(name="floor", rgba=[0.35, 0.4, 0.35, 1])
  spec.worldbody.add_light(pos=[0, 0, 4], dir=[0, 0, -1], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
  spec.worldbody.add_geom(
      name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.05], material="floor",
      contype=robot.TERRAIN_CONTYPE, conaffinity=robot.TERRAIN_CONAFFINITY)
  half = [stairs_lib.BOX_LENGTH / 2, stairs_lib.BOX_WIDTH / 2, stairs_lib.BOX_HEIGHT / 2]
  for i in range(cfg.n_boxes):
    # Start every box deep below the floor; the stair places them.
    spec.worldbody.add_geom(
        name=box_name(i), type=mujoco.mjtGeom.mjGEOM_BOX, size=half, material="stair",
        pos=[0, 0, -10.0 - i], contype=robot.TERRAIN_CONTYPE,
        conaffinity=robot.TERRAIN_CONAFFINITY)
  robot_model(rc).add_robot(spec, rc)
  spec.add_numeric(name="max_contact_points", data=[cfg.max_contact_points])
  track = spec.worldbody.add_camera(name="side", pos=[0.5, -3.5, 1.2], xyaxes=[1, 0, 0, 0, 0.3, 1])
  track.mode = mujoco.mjtCamLight.mjCAMLIGHT_TRACKCOM
  return spec


@functools.lru_cache(maxsize=8)
def _compiled(cfg: WorldConfig) -> mujoco.MjModel:
  return build_spec(cfg).compile()


def build_model(cfg: WorldConfig = WorldConfig()) -> mujoco.MjModel:
  """A fresh copy of the compiled world (robot + floor + `n_boxes` boxes, no stair placed)."""
  return _copy_model(_compiled(cfg))


def _copy_model(m: mujoco.MjModel) -> mujoco.MjModel:
  return copy.copy(m)


@dataclasses.dataclass(frozen=True)
class Ids:
  """Indices into a compiled world, looked up once."""

  box_geoms: np.ndarray  # (n_boxes,)
  rangefinder_adr: np.ndarray  # (12,) sensordata addresses
  quat_adr: int
  gyro_adr: int
  gps_adr: int
  flipper_angle_adr: np.ndarray  # (4,)
  track_geoms: np.ndarray  # (len(TRACK_GEOMS) of the robot's module,) geoms whose surface moves
  front_flipper_actuators: np.ndarray  # (2,)
  rear_flipper_actuators: np.ndarray  # (2,)

  @staticmethod
  def of(m: mujoco.MjModel) -> "Ids":
    def sadr(name):
      return int(m.sensor_adr[m.sensor(name).id])
    n_boxes = sum(1 for i in range(m.ngeom) if m.geom(i).name.startswith("stair_box"))
    return Ids(
        box_geoms=np.array([m.geom(box_name(i)).id for i in range(n_boxes)]),
        rangefinder_adr=np.array([sadr(n) for n in robot.RANGEFINDER_NAMES]),
        quat_adr=sadr("imu_quat"),
        gyro_adr=sadr("imu_gyro"),
        gps_adr=sadr("gps"),
        flipper_angle_adr=np.array([sadr(f"{n}_angle") for n in robot.FLIPPERS]),
        track_geoms=np.array([m.geom(n).id for n in _track_geom_names(m)]),
        front_flipper_actuators=np.array([m.actuator(n).id for n in robot.FRONT_FLIPPERS]),
        rear_flipper_actuators=np.array([m.actuator(n).id for n in robot.REAR_FLIPPERS]),
    )


def _track_geom_names(m: mujoco.MjModel) -> tuple[str, ...]:
  names = {m.geom(i).name for i in range(m.ngeom)}
  return robot_v4.TRACK_GEOM_NAMES if "hull" in names else robot.TRACK_GEOM_NAMES


def compile_with_stair(cfg: WorldConfig, stair: stairs_lib.Stair) -> mujoco.MjModel:
  """A model compiled with the stair in place, for C MuJoCo.

  C MuJoCo caches static-geom bounding data at compile time: moving the stair boxes of a
  compiled model silently breaks their collisions (the robot drives through), so every C world
  is compiled with its stair (about 2 ms). MJX has no such cache: it batches `geom_pos`.
  """
  if stair.n_boxes != cfg.n_boxes:
    raise ValueError(f"stair has {stair.n_boxes} boxes, world has {cfg.n_boxes}")
  spec = build_spec(cfg)
  terrain = stair.terrain()
  for i, (pos, quat, size) in enumerate(zip(terrain.box_pos, terrain.box_quat,
                                            terrain.box_size)):
    geom = spec.geom(box_name(i))
    geom.pos, geom.quat, geom.size = pos, quat, size
  return spec.compile()


def start_pose(stair: stairs_lib.Stair, cfg: robot.RobotConfig = DEFAULT_ROBOT,
               x_offset: float = 0.0, yaw: float = 0.0) -> np.ndarray:
  """Free-joint qpos (7,) that sets the robot down on the start landing, facing +x."""
  x = -START_GAP - cfg.chassis_length / 2 - cfg.track_radius + x_offset
  # Base centre above the ground: the tracks' axis is at `axle_z` under it.
  z = stair.start_height + cfg.track_radius - cfg.axle_z + 0.01
  return np.array([x, 0.0, z, np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def track_surfacevel(speed: float, yaw_rate: float, cfg: robot.RobotConfig) -> np.ndarray:
  """Surface velocity rows (n_track_geoms, 6) for a forward speed (m/s) and a yaw rate (rad/s,
  positive turns left), written to `model.geom_surfacevel[ids.track_geoms]`."""
  return robot_model(cfg).track_surfacevel(speed - yaw_rate * cfg.track_y,
                                           speed + yaw_rate * cfg.track_y, cfg)
