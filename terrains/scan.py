"""A simulated Velodyne VLP-16 scan of a staircase, by ray casting in C MuJoCo.

We have no real scan of the paper's 7-step stair, so the pipeline is proven on this one: 16
beams over +-15 deg, 0.2 deg azimuth steps over a front sector, Gaussian range noise, random
dropouts, and occlusion for free (each ray stops at the first surface it meets).
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from terrains import stairs as stairs_lib

# The paper's LiDAR stair had 7 steps; we take a steep industrial stair: rise 0.19 m, tread
# 0.25 m (37 deg), the steepest the crawler climbs at all in our sweeps.
LIDAR_STAIR = dict(n_steps=7, rise=0.19, tread=0.25)


@dataclasses.dataclass(frozen=True)
class Vlp16:
  beams: int = 16
  vertical_fov_deg: float = 30.0  # +-15 deg.
  azimuth_step_deg: float = 0.2
  sector_deg: float = 90.0  # Only the sector facing the stair is kept.
  range_noise: float = 0.025  # m, 1 sigma.
  dropout: float = 0.02  # Fraction of returns lost.
  max_range: float = 12.0
  # Pose of the first scan: 3.5 m before the first step, on a 1.9 m mast (above the top
  # landing: a tread is seen only from above), tilted 25 deg down.
  position: tuple[float, float, float] = (-3.5, 0.0, 1.9)
  pitch_deg: float = -25.0
  # The scans are accumulated while the sensor approaches the stair, as a robot mapping it
  # would: one VLP-16 scan crosses each riser and tread in only one or two lines.
  approach: float = 2.5  # m travelled toward the stair during the sweep ...
  scans: int = 12  # ... in this many scans.


def directions(sensor: Vlp16) -> np.ndarray:
  """Unit ray directions (n, 3) in the world, the sensor pitched about +y."""
  el = np.deg2rad(np.linspace(-sensor.vertical_fov_deg / 2, sensor.vertical_fov_deg / 2,
                              sensor.beams))
  half = sensor.sector_deg / 2
  az = np.deg2rad(np.arange(-half, half + 1e-9, sensor.azimuth_step_deg))
  el, az = np.meshgrid(el, az, indexing="ij")
  v = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1).reshape(-1, 3)
  p = np.deg2rad(sensor.pitch_deg)  # Nose-down tilt: rotate x toward -z.
  rot = np.array([[np.cos(p), 0, -np.sin(p)], [0, 1, 0], [np.sin(p), 0, np.cos(p)]])
  return v @ rot.T


def terrain_model(stair: stairs_lib.Stair) -> mujoco.MjModel:
  spec = mujoco.MjSpec()
  spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 1])
  half = [stairs_lib.BOX_LENGTH / 2, stairs_lib.BOX_WIDTH / 2, stairs_lib.BOX_HEIGHT / 2]
  for pos in stair.box_centers():
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=half, pos=pos)
  return spec.compile()


def simulate_scan(stair: stairs_lib.Stair | None = None, sensor: Vlp16 = Vlp16(),
                  seed: int = 0) -> np.ndarray:
  """Points (N, 3) in the stair's frame (+x up the stair, z up) as the sensor sees them."""
  stair = stair or stairs_lib.stairs(**LIDAR_STAIR)
  m = terrain_model(stair)
  d = mujoco.MjData(m)
  mujoco.mj_forward(m, d)
  vec = directions(sensor)
  n = len(vec)
  rng = np.random.default_rng(seed)
  clouds = []
  for dx in np.linspace(0.0, sensor.approach, sensor.scans):
    origin = np.asarray(sensor.position, dtype=float) + [dx, 0.0, 0.0]
    geomid = np.zeros(n, np.int32)
    dist = np.zeros(n)
    mujoco.mj_multiRay(m, d, origin, vec.reshape(-1), None, True, -1, geomid, dist, None, n,
                       sensor.max_range)
    hit = (geomid >= 0) & (dist > 0) & (dist < sensor.max_range)
    hit &= rng.random(n) >= sensor.dropout
    r = dist[hit] + rng.normal(0.0, sensor.range_noise, hit.sum())
    clouds.append(origin + vec[hit] * r[:, None])
  return np.concatenate(clouds)
