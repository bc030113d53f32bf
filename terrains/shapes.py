"""Terrain kinds as box poses: one formula for NumPy (C MuJoCo worlds) and JAX (MJX worlds).

Every terrain is the same set of equally sized boxes (`BOX_LENGTH` x `BOX_WIDTH` x
`BOX_HEIGHT`) placed and turned differently, so one compiled model serves every kind: only
each box's position and orientation are per-world data. A terrain is five numbers per world
(kind, count, rise, tread, direction) and a seed:

  stair   `count` steps of `rise` / `tread`, up or down (`stairs.stairs`)
  gap     a ditch `tread` m wide and `rise` m deep between two platforms: the robot starts
          on the near one and must bridge to the far one (climb only)
  ramp    a slope of `rise` m over `tread` m (the angle atan(rise / tread)) up to a landing,
          or down from one
  rubble  `count` ridges across the lane, each a box turned 45 deg about the lane's normal
          with its top edge 0.03 m to `rise` m high (45 deg faces), spaced `tread` m apart with
          a jitter of +-20 %; heights and jitter come from `seed` (a hash both sides compute
          alike, bit for bit)

`box_poses(xp, ...)` gives centres (..., n_boxes, 3) and quaternions (..., n_boxes, 4),
`start_height` the start landing, `last_edge` the x the goal is measured from, with `xp`
NumPy or jax.numpy and every argument an array of the same leading shape.
"""

from __future__ import annotations

import math

BOX_LENGTH = 4.0  # Long enough to hold the start landing and the goal landing.
BOX_WIDTH = 3.0
BOX_HEIGHT = 3.0  # Reaches below the floor for every top height used here (<= 2.1 m).
# Where boxes a terrain does not use wait: far behind the start and below the floor, out of
# every contact and every rangefinder's reach.
PARKED_BOX = (-100.0, 0.0, -10.0 - BOX_HEIGHT / 2)

KINDS = ("stair", "gap", "ramp", "rubble")
STAIR, GAP, RAMP, RUBBLE = range(len(KINDS))
RUBBLE_MIN_HEIGHT = 0.03  # m: the lowest ridge (the rubble: 0.03-0.15 m).
RUBBLE_JITTER = 0.2  # Ridge spacing varies by +- this share of `tread`.

_L, _H = BOX_LENGTH / 2, BOX_HEIGHT / 2  # Half sizes along x and z.
# A box turned +45 deg about y has its top edge at local corner (-L, +H): that corner sits at
# (x, z) = ((H - L) / sqrt 2, (L + H) / sqrt 2) from the centre; the faces beside it slope 45
# deg and the next corners are more than 2 m lower (below the floor for any ridge used).
_RIDGE_DX, _RIDGE_DZ = (_H - _L) / math.sqrt(2), (_L + _H) / math.sqrt(2)
_RIDGE_QUAT = (math.cos(math.pi / 8), 0.0, math.sin(math.pi / 8), 0.0)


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


def _rubble(xp, count, rise, tread, seed, box):
  """Ridge tops (x, z) (..., n_boxes) of a rubble lane."""
  s = seed[..., None]
  height = RUBBLE_MIN_HEIGHT + unit_hash(xp, s, 2 * box) * (rise[..., None] - RUBBLE_MIN_HEIGHT)
  jitter = xp.where(box > 0, (unit_hash(xp, s, 2 * box + 1) - 0.5) * 2 * RUBBLE_JITTER, 0.0)
  x = (box + jitter) * tread[..., None]
  return x, height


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
  ridge_x, _ = _rubble(xp, count, rise, tread, seed, box[..., None])
  return xp.where(kind == STAIR, box * tread,
                  xp.where(kind == RUBBLE, ridge_x[..., 0], tread))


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
  ridge_x, ridge_z = _rubble(xp, count, rise[..., 0], tread[..., 0], seed, box)
  rubble = (ridge_x - _RIDGE_DX, ridge_z - _RIDGE_DZ, box < count)

  x, z, used = stair
  for k, (kx, kz, ku) in ((GAP, gap), (RAMP, ramp), (RUBBLE, rubble)):
    x, z, used = (xp.where(kind == k, a, b) for a, b in ((kx, x), (kz, z), (ku, used)))
  parked = xp.asarray(PARKED_BOX, xp.float32)
  centers = xp.stack([x, zero, z], axis=-1).astype(xp.float32)
  centers = xp.where(used[..., None], centers, parked)

  half = theta / 2  # The slope turns about -y on a climb (nose up along +x), +y on a descent.
  ramp_q = xp.stack([xp.cos(half) + zero, zero,
                    xp.where(climb, -1.0, 1.0) * xp.sin(half) + zero, zero], -1)
  ridge_q = xp.asarray(_RIDGE_QUAT, xp.float32) + xp.zeros_like(ramp_q)
  identity = xp.asarray((1.0, 0.0, 0.0, 0.0), xp.float32) + xp.zeros_like(ramp_q)
  quats = xp.where(((kind == RAMP) & (box == 0))[..., None], ramp_q,
                   xp.where((kind == RUBBLE)[..., None], ridge_q, identity))
  return centers, quats.astype(xp.float32)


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
    rx, rz = _rubble(xp, xp.asarray(count), xp.asarray(rise, xp.float32),
                     xp.asarray(tread, xp.float32), xp.asarray(seed), box)
    return xp.max(xp.maximum(rz - xp.abs(x[..., None] - rx), 0.0), axis=-1)
  raise ValueError(f"height_at: kind {kind} is a stair (use Stair.height_at)")
