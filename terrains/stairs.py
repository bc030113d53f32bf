"""Stairs as a fixed set of boxes whose positions are data.

A stair is a profile of `n_boxes` vertical edges along +x with a top height behind each edge.
Every stair (any rise, tread, step count up to `n_boxes`, either direction) is the same set of
equally sized, overlapping boxes placed differently, so one compiled MJX model serves all of
them: only `geom_pos` changes per world. Units are metres; the robot drives along +x.

Climb: box i spans x in [edge_i, edge_i + BOX_LENGTH] with top tops_i (rising). The floor
plane z = 0 is the start landing, the last box the goal landing.
Descend: box i spans x in [edge_i - BOX_LENGTH, edge_i] with top tops_i (falling). Box 0 is the
start landing, the floor plane the goal landing.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import numpy as np

from terrains import shapes

Direction = Literal["climb", "descend"]
DIRECTIONS: tuple[Direction, ...] = ("climb", "descend")

# The boxes every terrain is made of, and where unused ones wait (`terrains.shapes`).
BOX_LENGTH, BOX_WIDTH, BOX_HEIGHT = shapes.BOX_LENGTH, shapes.BOX_WIDTH, shapes.BOX_HEIGHT
PARKED_BOX = shapes.PARKED_BOX

# Paper's training distribution (method section): rise U(0, 0.3) m, tread U(0.15, 0.2) m.
RANDOM_RISE = (0.0, 0.3)
RANDOM_TREAD = (0.15, 0.2)
RANDOM_STEPS = 5

# As the paper chose its step: one the 45/45 robot cannot climb. Physics v3 capability map
# (benchmarks/RESULTS.md): 45/45 climbs 0.10 m and fails 0.15 m and above (0.22 and 0.24 m from
# every start of tests/physics/test_robot.py); raised front flippers (40/0) climb up to 0.30 m and the
# scripted front-up / rear-push sequence up to 0.40 m.
SINGLE_STEP_RISE = 0.22
# A building stair (rise 0.16 m, tread 0.28 m: 29.7 deg), five steps.
MULTI_STEP = dict(n_steps=5, rise=0.16, tread=0.28)


@dataclasses.dataclass(frozen=True)
class Stair:
  """One stair world.

  Attributes:
    edges: x of each box's step edge (n_boxes,), m.
    tops: top height of each box (n_boxes,), m.
    direction: "climb" or "descend".
    rise, tread: the nominal step size (m), for logs; 0 where not meaningful.
  """

  edges: np.ndarray
  tops: np.ndarray
  direction: Direction
  rise: float = 0.0
  tread: float = 0.0
  # Another terrain kind (`terrains.shapes`: gap, ramp, rubble, blocks) made of the same
  # boxes: `count` its steps / ridges / blocks, `seed` its rubble or blocks; `edges` / `tops`
  # are then unused zeros.
  kind: str = "stair"
  count: int = 0
  seed: int = 0

  @property
  def n_boxes(self) -> int:
    return len(self.edges)

  @property
  def n_steps(self) -> int:
    """Distinct steps (boxes past the last step repeat it); a ridge or block count, 1 for a
    gap or a ramp."""
    if self.kind != "stair":
      return self.count
    return int(np.sum(np.diff(self.edges) > 0)) + 1

  def _shape(self, fn, *extra):
    args = [np.asarray([v]) for v in (shapes.KINDS.index(self.kind), self.count, self.rise,
                                      self.tread, 0 if self.direction == "climb" else 1)]
    return fn(np, *args, *extra)

  @property
  def start_height(self) -> float:
    """Height of the start landing."""
    if self.kind != "stair":
        return float(self._shape(shapes.start_height)[0])
    return float(self.tops[0]) if self.direction == "descend" else 0.0

  @property
  def goal_height(self) -> float:
    if self.kind in ("gap", "ramp"):
      return float(self.rise) if self.direction == "climb" else 0.0
    if self.kind != "stair":
      return 0.0
    return float(self.tops[-1]) if self.direction == "climb" else 0.0

  @property
  def last_edge(self) -> float:
    if self.kind != "stair":
        return float(self._shape(shapes.last_edge, np.asarray([self.seed]))[0])
    return float(self.edges[-1])

  def box_quats(self) -> np.ndarray:
    """Orientations of the boxes (n_boxes, 4), MuJoCo's (w, x, y, z); a stair's are upright."""
    if self.kind == "stair":
      return np.tile([1.0, 0.0, 0.0, 0.0], (self.n_boxes, 1))
    return np.asarray(self._poses()[1], float)

  def terrain(self) -> shapes.Terrain:
    """This world's `Terrain`: what C MuJoCo compiles (`world.compile_with_stair`)."""
    return shapes.Terrain(self.box_centers(), self.box_quats(), self.box_sizes(),
                          self.start_height, self.last_edge)

  def box_sizes(self) -> np.ndarray:
    """Half sizes of the boxes (n_boxes, 3), for `geom_size`: the model's box but for
    blocks (`terrains.shapes.box_sizes`)."""
    if self.kind not in shapes.SIZED_KINDS:
      return np.tile([BOX_LENGTH / 2, BOX_WIDTH / 2, BOX_HEIGHT / 2], (self.n_boxes, 1))
    return np.asarray(self._shape(shapes.box_sizes, np.asarray([self.seed]), self.n_boxes)[0],
                      float)

  def _poses(self):
    centers, quats = self._shape(shapes.box_poses, np.asarray([self.seed]), self.n_boxes)
    return centers[0], quats[0]

  def box_centers(self) -> np.ndarray:
    """Centres of the boxes (n_boxes, 3), for `geom_pos`: one box per step; the boxes past the
    last step are parked far from the robot (stacked copies of the last box generated every
    contact once per copy, which flipped borderline outcomes)."""
    if self.kind != "stair":
      return np.asarray(self._poses()[0], float)
    offset = BOX_LENGTH / 2 if self.direction == "climb" else -BOX_LENGTH / 2
    centers = np.stack(
        [self.edges + offset, np.zeros_like(self.edges), self.tops - BOX_HEIGHT / 2], axis=1)
    centers[self.n_steps:] = PARKED_BOX
    return centers

  def height_at(self, x: np.ndarray | float) -> np.ndarray:
    """Terrain height under x (the highest box covering x, or the floor)."""
    if self.kind != "stair":
        return shapes.height_at(np, shapes.KINDS.index(self.kind), self.count, self.rise,
                              self.tread, 0 if self.direction == "climb" else 1, self.seed, x)
    x = np.asarray(x, dtype=float)[..., None]
    if self.direction == "climb":
      covers = (x >= self.edges) & (x <= self.edges + BOX_LENGTH)
    else:
      covers = (x <= self.edges) & (x >= self.edges - BOX_LENGTH)
    return np.max(np.where(covers, self.tops, 0.0), axis=-1, initial=0.0)


def stairs(n_steps: int, rise: float, tread: float, direction: Direction = "climb",
           n_boxes: int | None = None) -> Stair:
  """A regular stair of `n_steps` steps, padded to `n_boxes` boxes.

  Padding repeats the last box, so a 1-step stair and a 5-step stair share one structure.
  """
  n_boxes = max(n_steps, RANDOM_STEPS) if n_boxes is None else n_boxes
  if not 1 <= n_steps <= n_boxes:
    raise ValueError(f"n_steps must be in [1, {n_boxes}], got {n_steps}")
  if rise < 0 or tread <= 0:
    raise ValueError(f"need rise >= 0 and tread > 0, got rise={rise}, tread={tread}")
  if direction not in DIRECTIONS:
    raise ValueError(f"direction must be one of {DIRECTIONS}, got {direction!r}")
  i = np.minimum(np.arange(n_boxes), n_steps - 1)
  edges = i * tread
  tops = (i + 1) * rise if direction == "climb" else (n_steps - i) * rise
  return Stair(edges.astype(float), tops.astype(float), direction, float(rise), float(tread))


def terrain(kind: str, count: int, rise: float, tread: float, direction: Direction = "climb",
            seed: int = 0, n_boxes: int = RANDOM_STEPS) -> Stair:
  """A terrain of any kind of `terrains.shapes` (a stair: `stairs(count, rise, tread, ...)`)."""
  if kind == "stair":
    return stairs(count, rise, tread, direction, n_boxes=n_boxes)
  if kind not in shapes.KINDS:
    raise ValueError(f"unknown terrain kind {kind!r}; choose one of {', '.join(shapes.KINDS)}")
  if not 1 <= count <= n_boxes or rise < 0 or tread <= 0 or direction not in DIRECTIONS:
    raise ValueError(f"{kind}: need 1 <= count <= {n_boxes}, rise >= 0, tread > 0 and a "
                     f"direction of {DIRECTIONS}; got {count}, {rise}, {tread}, {direction!r}")
  zeros = np.zeros(n_boxes)
  return Stair(zeros, zeros.copy(), direction, float(rise), float(tread), kind, int(count),
               int(seed))


def random_stairs(rng: np.random.Generator, direction: Direction, n_boxes: int = RANDOM_STEPS,
                  rise_range=RANDOM_RISE, tread_range=RANDOM_TREAD) -> Stair:
  """A stair from the paper's training distribution, deterministic for `rng`."""
  rise = rng.uniform(*rise_range)
  tread = rng.uniform(*tread_range)
  return stairs(RANDOM_STEPS, rise, tread, direction, n_boxes=max(n_boxes, RANDOM_STEPS))


def preset(name: str, direction: Direction = "climb", n_boxes: int = RANDOM_STEPS) -> Stair:
  """Named evaluation stairs: "single-step" or "multi-step"."""
  if name == "single-step":
    return stairs(1, SINGLE_STEP_RISE, 0.3, direction, n_boxes=n_boxes)
  if name == "multi-step":
    return stairs(direction=direction, n_boxes=max(n_boxes, MULTI_STEP["n_steps"]), **MULTI_STEP)
  raise ValueError(f"unknown stair preset {name!r}; choose single-step or multi-step")
