"""The named terrains of train, eval and drive, in one place.

  random       a stair of the paper's training distribution (rise U(0, 0.3) m, tread U(0.15, 0.2) m)
  steps, drops, kerbs, building, mix   a stair of that family (`terrains.families`)
  single-step  one 0.22 m step;  multi-step  5 steps of 0.16 / 0.28 m (a building stair)
  lidar        the stair reconstructed from the simulated VLP-16 scan, or from a cloud file
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from terrains import families, stairs

# `lidar` and `reconstruct` are imported where used: they import mujoco, which must not be
# loaded before mjx_flipper picks the OpenGL backend (mjx_flipper.io.gl, at its import).

PRESETS = ("single-step", "multi-step", "lidar")


def names() -> tuple[str, ...]:
  """Every terrain by name: the paper's three and the families (registered ones too)."""
  return (*PRESETS, *families.names())
PAPER = ("single-step", "multi-step", "lidar")  # The paper's evaluation terrains.

_LIDAR: dict = {}


def lidar_stair(direction: str, cloud: Path | None = None) -> stairs.Stair:
  """The LiDAR stair: the default simulated scan, or a user's cloud, reconstructed (cached).

  Raises `cloud_io.CloudError` (one line) for a bad cloud, ValueError for a direction that is
  not one (it read as a descent)."""
  from terrains import lidar, reconstruct
  if direction not in stairs.DIRECTIONS:
    raise ValueError(f"direction must be one of {stairs.DIRECTIONS}, got {direction!r}")
  if cloud not in _LIDAR:
    _LIDAR[cloud] = lidar.load_terrain(cloud).stair
  stair = _LIDAR[cloud]
  return stair if direction == "climb" else reconstruct.descending(stair)


def directions(name: str) -> tuple[str, ...]:
  """The directions terrain `name` can be run in (`steps` only up, `drops` only down)."""
  return families.FAMILIES[name].directions if name in families.FAMILIES else stairs.DIRECTIONS


def stair(name: str, direction: str = "climb", seed: int = 0,
          cloud: Path | None = None) -> stairs.Stair:
  """The named terrain's stair; a family (`random`, `steps`, ...) draws one with `seed` (a
  stream training never uses: training draws in JAX from its own keys). A family that goes
  one way only (`steps` up, `drops` down) raises ValueError for the other direction."""
  if name == "lidar":
    return lidar_stair(direction, cloud)
  if name == "random":
    return stairs.random_stairs(np.random.default_rng(1000 + seed), direction)
  if name in families.names():
    return families.sample(name, np.random.default_rng(1000 + seed), direction)
  if name in PRESETS:
    return stairs.preset(name, direction)
  raise ValueError(f"unknown terrain {name!r}; choose {', '.join(names())}")


