"""Terrain kinds as boxes: one formula for NumPy (C MuJoCo worlds) and JAX (MJX worlds).

Every terrain is the same set of boxes placed, turned and (for `blocks`) sized differently, so
one compiled model serves every kind: each box's position, orientation and size are per-world
data. The stair, gap, ramp and rubble kinds keep the model's box (`BOX_LENGTH` x `BOX_WIDTH` x
`BOX_HEIGHT`). A terrain is five numbers per world (kind, count, rise, tread, direction) and a
seed:

  stair   `count` steps of `rise` / `tread`, up or down (`stairs.stairs`)
  gap     a ditch `tread` m wide and `rise` m deep between two platforms: the robot starts
          on the near one and must bridge to the far one (climb only)
  ramp    a slope of `rise` m over `tread` m (the angle atan(rise / tread)) up to a landing,
          or down from one
  rubble  `count` ridges across the lane, each a box turned 45 deg about the lane's normal
          with its top edge 0.03 m to `rise` m high (45 deg faces), spaced `tread` m apart with
          a jitter of +-20 %; heights and jitter come from `seed` (a hash both sides compute
          alike, bit for bit)
  blocks  `count` blocks of debris fixed on the floor (broken masonry: bricks, concrete
          blocks), each of its own size: 0.03 m to `rise` m high, 0.10-0.40 m long and wide,
          its centre up to 0.30 m left or right of the lane's centre line (under one track,
          both, or the belly) and turned any way about the vertical, one every `tread` m
          (+-20 %); all from `seed`

`terrain(xp, ...)` gives a `Terrain`, the data a world is built from: `box_poses` (centres
(..., n_boxes, 3) and quaternions (..., n_boxes, 4)), `box_sizes` (half sizes (..., n_boxes,
3)), `start_height` the start landing, `last_edge` the x the goal is measured from, with `xp`
NumPy or jax.numpy and every argument an array of the same leading shape.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

BOX_LENGTH = 4.0  # Long enough to hold the start landing and the goal landing.
BOX_WIDTH = 3.0
BOX_HEIGHT = 3.0  # Reaches below the floor for every top height used here (<= 2.1 m).
# Where boxes a terrain does not use wait: far behind the start and below the floor, out of
# every contact and every rangefinder's reach.
PARKED_BOX = (-100.0, 0.0, -10.0 - BOX_HEIGHT / 2)

KINDS = ("stair", "gap", "ramp", "rubble", "blocks")
STAIR, GAP, RAMP, RUBBLE, BLOCKS = range(len(KINDS))
TURNED_KINDS = ("ramp", "rubble", "blocks")  # Kinds with boxes not upright: MJX batches quats.
SIZED_KINDS = ("blocks",)  # Kinds whose boxes are not the model's: MJX batches their sizes.
RUBBLE_MIN_HEIGHT = 0.03  # m: the lowest ridge or block (the rubble: 0.03-0.15 m).
RUBBLE_JITTER = 0.2  # Ridge / block spacing varies by +- this share of `tread`.
# Blocks span a brick's width (0.10 m; a UK brick is 0.215 x 0.1025 x 0.065 m) to a
# concrete block's length (0.44 m) in plan; their centres stay within 0.30 m of the centre
# line, so every block is under a track (centres at +-0.20 m) or the belly between them.
BLOCK_PLAN = (0.10, 0.40)  # m: each side of a block's footprint, uniform.
BLOCK_LANE = 0.30  # m: |y| of a block's centre, at most.
# Debris lies at any angle: a block's yaw is uniform over every orientation of a rectangle
# (a half turn maps one onto itself).
BLOCK_YAW = math.radians(90.0)
# m: the first block's centre past x = 0, where every terrain begins: a block's reach from its
# centre is at most 0.28 m (0.4 x 0.4 m turned 45 deg), so the robot, parked START_GAP short
# of x = 0, starts clear of it.
BLOCK_START = 0.2

_L, _H = BOX_LENGTH / 2, BOX_HEIGHT / 2  # Half sizes along x and z.
# A box turned +45 deg about y has its top edge at local corner (-L, +H): that corner sits at
# (x, z) = ((H - L) / sqrt 2, (L + H) / sqrt 2) from the centre; the faces beside it slope 45
# deg and the next corners are more than 2 m lower (below the floor for any ridge used).
_RIDGE_DX, _RIDGE_DZ = (_H - _L) / math.sqrt(2), (_L + _H) / math.sqrt(2)
_RIDGE_QUAT = (math.cos(math.pi / 8), 0.0, math.sin(math.pi / 8), 0.0)


class Terrain(NamedTuple):
  """A terrain as data: NumPy arrays for one C world (`terrains.stairs.Stair.terrain`, which
  `world.compile_with_stair` compiles), JAX arrays with a leading world axis for the MJX
  worlds (`randomize.terrain_of`, which they batch into their model and start state)."""

  box_pos: Any  # (..., n_boxes, 3) box centres, m
  box_quat: Any  # (..., n_boxes, 4) box orientations, MuJoCo's (w, x, y, z)
  box_size: Any  # (..., n_boxes, 3) box half sizes, m
  start_height: Any  # (...,) the start landing's height, m
  last_edge: Any  # (...,) the x past which the goal is measured (`world.goal_x`), m


def terrain(xp, kind, count, rise, tread, direction, seed, n_boxes: int) -> Terrain:
  """The `Terrain` of terrains given by their five numbers and seed (arrays of one shape)."""
  pos, quat = box_poses(xp, kind, count, rise, tread, direction, seed, n_boxes)
  return Terrain(pos, quat, box_sizes(xp, kind, count, rise, tread, direction, seed, n_boxes),
                 start_height(xp, kind, count, rise, tread, direction),
                 last_edge(xp, kind, count, rise, tread, direction, seed))


def unit_hash(xp, seed, i):
  """A uniform number in [0, 1) for (seed, i), equal in NumPy and JAX: uint32 mixing
  (a murmur-style finaliser), so C and MJX worlds of one seed hold the same rubble."""
  h = xp.asarray(seed).astype(xp.uint32) * xp.uint32(0x9E3779B1) \
      + (xp.asarray(i).astype(xp.uint32) + xp.uint32(1)) * xp.uint32(0x85EBCA77)
  h = h ^ (h >> xp.uint32(15))
  h = h * xp.uint32(0x2C1B3C6D)
  h = h ^ (h >> xp.uint32(12))
  h = h * xp.uint32(0x297A2D39)
  h = h ^ (h >> xp.uint32(15))
  return (h >> xp.uint32(8)).astype(xp.float32) / xp.float32(2 ** 24)


def _rubble(xp, rise, tread, seed, box):
  """Ridge tops (x, z) (..., n_boxes) of a rubble lane."""
  s = seed[..., None]
  height = RUBBLE_MIN_HEIGHT + unit_hash(xp, s, 2 * box) * (rise[..., None] - RUBBLE_MIN_HEIGHT)
  jitter = xp.where(box > 0, (unit_hash(xp, s, 2 * box + 1) - 0.5) * 2 * RUBBLE_JITTER, 0.0)
  x = (box + jitter) * tread[..., None]
  return x, height


def _blocks(xp, rise, tread, seed, box):
  """Blocks (..., n_boxes): centre x, y, height, half length, half width, yaw."""
  s = seed[..., None]
  u = lambda k: unit_hash(xp, s, 16 * box + k)  # Own stream indices: not rubble's.
  height = RUBBLE_MIN_HEIGHT + u(0) * (rise[..., None] - RUBBLE_MIN_HEIGHT)
  jitter = xp.where(box > 0, (u(1) - 0.5) * 2 * RUBBLE_JITTER, 0.0)
  x = BLOCK_START + (box + jitter) * tread[..., None]
  side = lambda k: (BLOCK_PLAN[0] + u(k) * (BLOCK_PLAN[1] - BLOCK_PLAN[0])) / 2
  y = (u(4) - 0.5) * 2 * BLOCK_LANE
  yaw = (u(5) - 0.5) * 2 * BLOCK_YAW
  return x, y, height, side(2), side(3), yaw


def start_height(xp, kind, count, rise, tread, direction):
  """Height of the start landing (...,), m."""
  descend = direction == 1
  return xp.where(kind == STAIR, xp.where(descend, count * rise, 0.0),
                  xp.where(kind == GAP, rise,
                           xp.where((kind == RAMP) & descend, rise, 0.0)))


def last_edge(xp, kind, count, rise, tread, direction, seed):
  """x (...,) past which the goal is measured (`world.goal_x`): the last step edge, the far
  platform's edge, the ramp's top or foot, the last ridge."""
  box = xp.asarray(count) - 1
  ridge_x, _ = _rubble(xp, rise, tread, seed, box[..., None])
  # A block's far end: its centre plus its footprint's reach along x, turned.
  bx, _, _, hl, hw, yaw = _blocks(xp, rise, tread, seed, box[..., None])
  block_x = (bx + xp.abs(xp.cos(yaw)) * hl + xp.abs(xp.sin(yaw)) * hw)[..., 0]
  return xp.where(kind == STAIR, box * tread,
                  xp.where(kind == RUBBLE, ridge_x[..., 0],
                           xp.where(kind == BLOCKS, block_x, tread)))


def box_poses(xp, kind, count, rise, tread, direction, seed, n_boxes: int):
  """Centres (..., n_boxes, 3) and quaternions (..., n_boxes, 4) of a terrain's boxes; boxes
  it does not use are parked (`PARKED_BOX`), as a stair's are."""
  kind, count, direction = (xp.asarray(a)[..., None] for a in (kind, count, direction))
  rise, tread = (xp.asarray(a, xp.float32)[..., None] for a in (rise, tread))
  seed = xp.asarray(seed)
  box = xp.arange(n_boxes)
  zero = xp.zeros_like(rise * box)
  climb = direction == 0
  top = lambda z: z - _H  # A flat box's centre z for a top at z.

  # stair: one box per step from the step's edge, with the step's top.
  i = xp.minimum(box, count - 1)
  tops = xp.where(climb, i + 1, count - i) * rise
  stair_x = i * tread + xp.where(climb, _L, -_L)
  stair = (stair_x, top(tops), box < count)

  # gap: the near platform ends at x = 0, the far one starts at x = tread; both `rise` high.
  gap = (xp.where(box == 0, -_L, tread + _L), top(rise + zero), box < 2)

  # ramp: box 0 is the slope, box 1 the landing (climb: beyond the top; descend: the start).
  theta = xp.arctan2(rise, tread)
  c, s = xp.cos(theta), xp.sin(theta)
  # Climb: the slope's top face ends at the corner (tread, rise), running down-back along
  # -(c, s); descend: it starts at (0, rise) running down-forward along (c, -s).
  up_x, up_z = tread - _L * c + _H * s, rise - _L * s - _H * c
  down_x, down_z = _L * c - _H * s, rise - _L * s - _H * c
  ramp_x = xp.where(box == 0, xp.where(climb, up_x, down_x),
                    xp.where(climb, tread + _L, -_L))
  ramp_z = xp.where(box == 0, xp.where(climb, up_z, down_z), top(rise + zero))
  ramp = (ramp_x, ramp_z, box < 2)

  # rubble: ridges whose top edges are at (x, height).
  ridge_x, ridge_z = _rubble(xp, rise[..., 0], tread[..., 0], seed, box)
  rubble = (ridge_x - _RIDGE_DX, ridge_z - _RIDGE_DZ, box < count)

  # blocks: standing on the floor, each its own height (`box_sizes`).
  block_x, block_y, block_h, _, _, yaw = _blocks(xp, rise[..., 0], tread[..., 0], seed, box)
  blocks = (block_x, block_h / 2, box < count)

  x, z, used = stair
  for k, (kx, kz, ku) in ((GAP, gap), (RAMP, ramp), (RUBBLE, rubble), (BLOCKS, blocks)):
    x, z, used = (xp.where(kind == k, a, b) for a, b in ((kx, x), (kz, z), (ku, used)))
  y = xp.where(kind == BLOCKS, block_y, zero)
  parked = xp.asarray(PARKED_BOX, xp.float32)
  centers = xp.stack([x, y, z], axis=-1).astype(xp.float32)
  centers = xp.where(used[..., None], centers, parked)

  half = theta / 2  # The slope turns about -y on a climb (nose up along +x), +y on a descent.
  ramp_q = xp.stack([xp.cos(half) + zero, zero,
                    xp.where(climb, -1.0, 1.0) * xp.sin(half) + zero, zero], -1)
  ridge_q = xp.asarray(_RIDGE_QUAT, xp.float32) + xp.zeros_like(ramp_q)
  identity = xp.asarray((1.0, 0.0, 0.0, 0.0), xp.float32) + xp.zeros_like(ramp_q)
  block_q = xp.stack([xp.cos(yaw / 2) + zero, zero, zero, xp.sin(yaw / 2) + zero], -1)
  quats = xp.where(((kind == RAMP) & (box == 0))[..., None], ramp_q,
                   xp.where((kind == RUBBLE)[..., None], ridge_q,
                            xp.where(((kind == BLOCKS) & used)[..., None], block_q, identity)))
  return centers, quats.astype(xp.float32)


def box_sizes(xp, kind, count, rise, tread, direction, seed, n_boxes: int):
  """Half sizes (..., n_boxes, 3) of a terrain's boxes: the model's box (`BOX_LENGTH` / 2,
  ...) but for the blocks a `blocks` terrain stands up (its parked ones keep the model's)."""
  kind, count = (xp.asarray(a)[..., None] for a in (kind, count))
  rise, tread = (xp.asarray(a, xp.float32) for a in (rise, tread))
  box = xp.arange(n_boxes)
  _, _, height, half_l, half_w, _ = _blocks(xp, rise, tread, xp.asarray(seed), box)
  block = xp.stack([half_l, half_w, height / 2], axis=-1)
  model = xp.asarray((_L, BOX_WIDTH / 2, _H), xp.float32) + xp.zeros_like(block)
  return xp.where(((kind == BLOCKS) & (box < count))[..., None], block, model).astype(xp.float32)


def height_at(xp, kind, count, rise, tread, direction, seed, x):
  """Terrain height (m) under x (one terrain: scalar parameters, x any shape); for plots."""
  x = xp.asarray(x, xp.float32)
  if kind == GAP:
    return xp.where((x <= 0) | (x >= tread), rise, 0.0)
  if kind == RAMP:
    slope = xp.clip(x / tread, 0.0, 1.0)
    return rise * (slope if direction == 0 else 1.0 - slope)
  if kind == RUBBLE:
    box = xp.arange(count)
    rx, rz = _rubble(xp, xp.asarray(rise, xp.float32),
                     xp.asarray(tread, xp.float32), xp.asarray(seed), box)
    return xp.max(xp.maximum(rz - xp.abs(x[..., None] - rx), 0.0), axis=-1)
  if kind == BLOCKS:  # Along the lane's centre line (y = 0).
    box = xp.arange(count)
    bx, by, h, hl, hw, yaw = _blocks(xp, xp.asarray(rise, xp.float32),
                                     xp.asarray(tread, xp.float32), xp.asarray(seed), box)
    dx, dy = x[..., None] - bx, -by
    u, v = xp.cos(yaw) * dx + xp.sin(yaw) * dy, -xp.sin(yaw) * dx + xp.cos(yaw) * dy
    return xp.max(xp.where((xp.abs(u) <= hl) & (xp.abs(v) <= hw), h, 0.0), axis=-1)
  raise ValueError(f"height_at: kind {kind} is a stair (use Stair.height_at)")
