"""Randomized worlds: which stair each env gets, and the batched MJX model that holds them.

`sample_stairs` draws the terrain's geometry and the schedule's direction (Table I blocks,
mixed, or one direction); `terrain_of` turns them into `terrains.shapes.Terrain`s (box
positions, orientations and sizes, start height, goal edge); `stair_model` makes one MJX
model with a per-env `geom_pos` (and `geom_quat`, `geom_size` where the terrain needs them)
and the vmap `in_axes` that batch it, so one compiled model serves every terrain. `stairs_of`
packs `terrains.stairs.Stair`s (eval, held-out, Gym)
into the same per-env arrays.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from mjx_flipper.core import task
from terrains import families, shapes
from terrains import stairs as stairs_lib

SCHEDULES = ("paper", "mixed", "climb", "descend")
PRESET_TERRAINS = ("single-step", "multi-step", "lidar")


def terrains() -> tuple[str, ...]:
  """Training terrains: a family draws a new stair per episode (registered ones too); a named
  stair is the same every episode."""
  return (*families.names(), *PRESET_TERRAINS)


def _family_draw(name: str, key, n: int):
  """(n_steps, rise, tread, forced direction: -1 the schedule's, else CLIMB / DESCEND, kind,
  seed) (n,) of family `name`, or of a mix (each env picks a member by its weight)."""
  weights_of = families.members(name)
  members = tuple(weights_of)
  fams = [families.FAMILIES[m] for m in members]
  k_fam, k_steps, k_rise, k_tread = jax.random.split(key, 4)
  k_seed = jax.random.fold_in(key, 1)  # Apart from the four draws stair runs always made.
  table = lambda f: jnp.asarray([f(fam) for fam in fams], jnp.float32)
  if len(fams) > 1:
    # Shares in float64 on the host: weights of any finite size stay finite in float32.
    shares = np.asarray([weights_of[m] for m in members], np.float64)
    i = jax.random.choice(k_fam, len(fams), (n,), p=jnp.asarray(shares / shares.sum(),
                                                              jnp.float32))
  else:
    i = jnp.zeros((n,), jnp.int32)
  pick = lambda f: table(f)[i]
  u = jax.random.uniform(k_steps, (n,))
  lo, hi = pick(lambda f: f.steps[0]), pick(lambda f: f.steps[1])
  n_steps = jnp.minimum(lo + jnp.floor(u * (hi - lo + 1)), hi).astype(jnp.int32)
  uniform = lambda k, lo, hi: lo + jax.random.uniform(k, (n,)) * (hi - lo)
  rise = uniform(k_rise, pick(lambda f: f.rise[0]), pick(lambda f: f.rise[1]))
  tread = uniform(k_tread, pick(lambda f: f.tread[0]), pick(lambda f: f.tread[1]))
  # A ramp draws its angle uniformly (the same uniform as the tread): run = rise / tan(angle).
  slope = jnp.deg2rad(uniform(k_tread, pick(lambda f: (f.slope_deg or (45, 45))[0]),
                              pick(lambda f: (f.slope_deg or (45, 45))[1])))
  tread = jnp.where(pick(lambda f: f.slope_deg is not None) > 0, rise / jnp.tan(slope), tread)
  forced = pick(lambda f: -1 if len(f.directions) > 1 else
                (task.CLIMB if f.directions[0] == "climb" else task.DESCEND)).astype(jnp.int32)
  kind = pick(lambda f: shapes.KINDS.index(f.kind)).astype(jnp.int32)
  seed = jax.random.randint(k_seed, (n,), 0, 2 ** 31 - 1, jnp.int32)
  return n_steps, rise, tread, forced, kind, seed


def sample_stairs(cfg: task.EnvConfig, key, n: int, episodes_done) -> task.Stairs:
  """New stairs for n envs: the terrain's geometry and the schedule's direction (a family
  that goes one way only, `steps` up and `drops` down, keeps its own)."""
  k_geom, k_dir = jax.random.split(key)
  if cfg.terrain in families.names():
    n_steps, rise, tread, forced, kind, seed = _family_draw(cfg.terrain, k_geom, n)
  else:
    steps, r, t = terrain_steps(cfg.terrain, cfg.world.n_boxes)
    n_steps = jnp.full((n,), steps, jnp.int32)
    rise, tread = jnp.full((n,), r), jnp.full((n,), t)
    forced = jnp.full((n,), -1, jnp.int32)
    kind = seed = jnp.zeros((n,), jnp.int32)  # A named stair: a stair, no rubble.
  if cfg.schedule == "paper":  # Table I: blocks of climbs, then descents, alternating.
    direction = jnp.full((n,), (episodes_done // cfg.block_episodes) % 2, jnp.int32)
  elif cfg.schedule == "mixed":
    direction = jax.random.bernoulli(k_dir, 0.5, (n,)).astype(jnp.int32)
  else:
    direction = jnp.full((n,), task.CLIMB if cfg.schedule == "climb" else task.DESCEND,
                         jnp.int32)
  direction = jnp.where(forced >= 0, forced, direction)
  return task.Stairs(n_steps, rise.astype(jnp.float32), tread.astype(jnp.float32), direction,
                     kind, seed)


def stairs_of(stairs: Sequence[stairs_lib.Stair]) -> task.Stairs:
  """Per-env arrays (n,) of `Stair`s; a LiDAR stair counts as its mean rise and tread."""
  return task.Stairs(
      jnp.asarray([s.n_steps for s in stairs], jnp.int32),
      jnp.asarray([float(s.rise) for s in stairs], jnp.float32),
      jnp.asarray([float(s.tread) for s in stairs], jnp.float32),
      jnp.asarray([task.CLIMB if s.direction == "climb" else task.DESCEND for s in stairs],
                  jnp.int32),
      jnp.asarray([shapes.KINDS.index(s.kind) for s in stairs], jnp.int32),
      jnp.asarray([s.seed for s in stairs], jnp.int32))


def terrain_steps(terrain: str, n_boxes: int) -> tuple[int, float, float]:
  """(steps, rise, tread) of a fixed training terrain. The LiDAR stair is trained as the
  regular stair of its reconstruction's mean rise and tread (its steps differ by < 1 cm)."""
  if terrain == "lidar":
    from terrains import lidar
    s = lidar.cached_default_terrain().stair
  else:
    s = stairs_lib.preset(terrain, n_boxes=n_boxes)
  return s.n_steps, float(s.rise), float(s.tread)


def n_boxes_for(terrain: str) -> int:
  """Boxes the world needs for a training terrain."""
  if terrain in families.names():
    return families.n_boxes(terrain)
  if terrain in ("single-step", "multi-step"):
    return stairs_lib.RANDOM_STEPS
  return max(stairs_lib.RANDOM_STEPS, terrain_steps(terrain, stairs_lib.RANDOM_STEPS)[0])


def terrain_of(stair: task.Stairs, n_boxes: int) -> shapes.Terrain:
  """Each env's `Terrain` (boxes (n, n_boxes, ...), start height and last edge (n,)): the C
  worlds' `Stair.terrain` of the same numbers (one formula: `terrains.shapes`)."""
  return shapes.terrain(jnp, stair.kind, stair.n_steps, stair.rise, stair.tread,
                        stair.direction, stair.seed, n_boxes)


def quat_to_mat(q):
  """Rotation matrices (..., 3, 3) of unit quaternions (..., 4), MuJoCo's (w, x, y, z)."""
  w, x, y, z = (q[..., i] for i in range(4))
  return jnp.stack([
      jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
      jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
      jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def _kinds(terrain: str) -> set[str]:
  if terrain not in families.names():
    return {"stair"}
  return {families.FAMILIES[m].kind for m in families.members(terrain)}


def turns_boxes(terrain: str) -> bool:
  """Whether a training terrain holds boxes that are not upright (ramps, rubble, blocks):
  only then do the MJX worlds batch `geom_quat` (a stair-only run compiles what it always
  did)."""
  return bool(_kinds(terrain) & set(shapes.TURNED_KINDS))


def sizes_boxes(terrain: str) -> bool:
  """Whether a training terrain holds boxes of their own size (blocks): only then do the MJX
  worlds batch `geom_size` (with its bounds)."""
  return bool(_kinds(terrain) & set(shapes.SIZED_KINDS))


def with_boxes(field, box_geoms, values):
  """The model's per-geom `field` (ngeom, ...) for n worlds, with `values` (n, n_boxes, ...)
  in each world's box rows: (n, ngeom, ...)."""
  n = values.shape[0]
  wide = jnp.broadcast_to(field, (n,) + field.shape)
  return wide.at[:, box_geoms].set(values.reshape((n, len(box_geoms)) + field.shape[1:])
                                   .astype(field.dtype))


def size_fields(mx, box_geoms, sizes):
  """The batched model fields (n, ngeom, ...) of boxes of half sizes `sizes` (n, n_boxes, 3):
  `geom_size` and the bounds collision culls with (`geom_rbound`, the bounding sphere's
  radius, and `geom_aabb`, the local box: centre 0, half sizes), in `mx`'s layouts (MJX-JAX
  keeps an aabb as (ngeom, 6), MJX-Warp as (ngeom, 2, 3)), as C MuJoCo compiles them."""
  aabb = jnp.concatenate([jnp.zeros_like(sizes), sizes], -1)
  return {"geom_size": with_boxes(mx.geom_size, box_geoms, sizes),
          "geom_rbound": with_boxes(mx.geom_rbound, box_geoms, jnp.linalg.norm(sizes, axis=-1)),
          "geom_aabb": with_boxes(mx.geom_aabb, box_geoms, aabb)}


def stair_model(mx, geom_pos, shape=None):
  """The batched MJX model for per-env `geom_pos` (n, ngeom, 3) and any other per-env fields
  in `shape` (`geom_quat` (n, ngeom, 4) where a terrain turns its boxes, `size_fields` where
  it sizes them), and its vmap `in_axes`."""
  batched = {"geom_pos": geom_pos, **(shape or {})}
  in_axes = jax.tree.map(lambda _: None, mx).tree_replace({k: 0 for k in batched})
  return mx.tree_replace(batched), in_axes
