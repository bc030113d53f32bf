"""Terrain builders: every world's terrain is a `Terrain` (boxes with position, orientation
and size; start height; goal edge: `terrains.shapes`), from a stair (`stairs`), a family's
draw (`families`, named in `catalog`) or a LiDAR reconstruction (`lidar`, `reconstruct`)."""

from terrains.shapes import Terrain  # noqa: F401
