"""What the robot senses, read the same way from C MuJoCo and MJX sensordata.

All functions take NumPy or JAX arrays and return the same kind, so the learner's observation
code is one implementation for both physics backends.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from mjx_flipper.core import world

MAX_RANGE = 100.0  # m; readings beyond are misses.


def _xp(x):
  if isinstance(x, np.ndarray):
    return np
  import jax.numpy as jnp
  return jnp


class Measurement(NamedTuple):
  """One reading of the robot's sensors (leading batch axes allowed).

  Attributes:
    ranges: rangefinder distances (..., 12), m; no hit is reported as +inf.
    roll, pitch, yaw: attitude (...,), deg; pitch > 0 is nose up, roll > 0 is left side up.
    pos: GPS position of the base (..., 3), m.
    flippers: flipper joint angles (..., 4), deg, 0 = horizontal, > 0 = tip raised.
    rates: the IMU gyro's roll and pitch rates (..., 2), deg/s, signed as roll and pitch are
      (body frame: the rates of roll and pitch while the base is near level).
  """

  ranges: np.ndarray
  roll: np.ndarray
  pitch: np.ndarray
  yaw: np.ndarray
  pos: np.ndarray
  flippers: np.ndarray
  rates: np.ndarray


def healthy(qpos, qvel):
  """Whether each world's state (..., nq) / (..., nv) is finite, calm (|qvel| < 1e3) and above
  z = -2 m; a world that is not is reset, its transition not learned from."""
  xp = _xp(qpos)
  return (xp.all(xp.isfinite(qpos), -1) & xp.all(xp.abs(qvel) < 1e3, -1)
          & (qpos[..., 2] > -2.0))


def euler_deg(quat):
  """Roll, pitch (nose up > 0) and yaw in degrees from a unit quaternion (..., 4) [w x y z]."""
  xp = _xp(quat)
  w, x, y, z = quat[..., 0], quat[..., 1], quat[..., 2], quat[..., 3]
  roll = xp.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
  # Rotation about +y with positive angle lowers the nose, hence the minus sign.
  pitch = -xp.arcsin(xp.clip(2 * (w * y - z * x), -1.0, 1.0))
  yaw = xp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
  return xp.rad2deg(roll), xp.rad2deg(pitch), xp.rad2deg(yaw)


def from_sensordata(sensordata, ids: world.Ids) -> Measurement:
  """Splits sensordata (..., nsensordata) into a `Measurement`."""
  xp = _xp(sensordata)
  ranges = sensordata[..., ids.rangefinder_adr]
  # -1 means no hit: far. MJX 3.17 can also return ~1e13 for a miss.
  ranges = xp.where((ranges < 0) | (ranges > MAX_RANGE), xp.inf, ranges)
  quat = sensordata[..., ids.quat_adr:ids.quat_adr + 4]
  roll, pitch, yaw = euler_deg(quat)
  pos = sensordata[..., ids.gps_adr:ids.gps_adr + 3]
  flippers = xp.rad2deg(sensordata[..., ids.flipper_angle_adr])
  gyro = xp.rad2deg(sensordata[..., ids.gyro_adr:ids.gyro_adr + 3])
  # Pitch is nose up > 0, and a positive turn about the body's +y lowers the nose.
  rates = xp.stack([gyro[..., 0], -gyro[..., 1]], -1)
  return Measurement(ranges, roll, pitch, yaw, pos, flippers, rates)
