"""The named terrains of train, eval and drive, in one place.

  random       a stair of the training distribution (rise U(0, 0.3) m, tread U(0.15, 0.2) m)
  single-step  one 0.22 m step;  multi-step  5 steps of 0.16 / 0.28 m (a building stair)
  lidar        the stair reconstructed from the simulated VLP-16 scan, or from a cloud file
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from terrains import stairs

# `lidar` and `reconstruct` are imported where used: they import mujoco, which must not be
# loaded before mjx_flipper picks the OpenGL backend (mjx_flipper.gl, at its import).

NAMES = ("single-step", "multi-step", "lidar", "random")
PAPER = ("single-step", "multi-step", "lidar")  # The paper's evaluation terrains.

_LIDAR: dict = {}


def lidar_stair(direction: str, cloud: Path | None = None) -> stairs.Stair:
  """The LiDAR stair: the default simulated scan, or a user's cloud, reconstructed (cached).

  Raises `cloud_io.CloudError` (one line) for a bad cloud."""
  from terrains import lidar, reconstruct
  if cloud not in _LIDAR:
    _LIDAR[cloud] = lidar.load_terrain(cloud).stair
  stair = _LIDAR[cloud]
  return stair if direction == "climb" else reconstruct.descending(stair)


def stair(name: str, direction: str = "climb", seed: int = 0,
          cloud: Path | None = None) -> stairs.Stair:
  """The named terrain's stair; `random` draws from the training distribution with `seed`
  (a stream training never uses: training draws in JAX from its own keys)."""
  if name == "lidar":
    return lidar_stair(direction, cloud)
  if name == "random":
    return stairs.random_stairs(np.random.default_rng(1000 + seed), direction)
  if name in NAMES:
    return stairs.preset(name, direction)
  raise ValueError(f"unknown terrain {name!r}; choose {', '.join(NAMES)}")


