"""Terrain families: the distributions of stairs that train and evaluate a table.

Every family is a distribution over terrains of one kind (`terrains.shapes`: stairs, gaps,
ramps, rubble, blocks; steps, rise, tread, direction), so one compiled world serves them all:
only the boxes' positions, orientations and (blocks) sizes change. A rescue robot
meets kerbs, single ledges, building stairs and drop-offs; the paper trained and evaluated on
its `random` stairs, kept for the reproduction.

  steps     one step up, rise U(0.05, 0.50) m: past what any fixed pose climbs (0.30 m)
  drops     one step down, rise U(0.10, 0.35) m (the descent of `steps`)
  kerbs     2-3 steps, rise U(0.10, 0.30) m, tread U(0.25, 0.50) m, up or down
  building  5-10 steps, rise U(0.14, 0.20) m, tread U(0.24, 0.32) m (building-code range),
            up or down
  random    the paper's: 5 steps, rise U(0, 0.3) m, tread U(0.15, 0.2) m, up or down
  ledges    one step up, rise U(0.30, 0.40) m: above the reach of every fixed pose but one
            (20/-40 climbs to about 0.35 m) and within the scripted flipper sequence's
            (0.41 m): the band where flipper control decides
  mix       the stair families above in `MIX` proportions: the default for a table meant to
            be deployed (another mix of families is one `register_mix` call)
  gaps      a ditch 0.10-0.40 m wide, 0.25-0.35 m deep, between two platforms (forward only)
  ramps     a slope of 10-35 deg, 0.30-0.50 m high, up to a landing or down from one
  rubble    4-8 ridges across the lane, 0.03 m to 0.08-0.15 m high, 0.35-0.70 m apart
            (45 deg faces; forward only)
  blocks    4-8 fixed blocks of debris, each 0.03 m to 0.10-0.15 m high and 0.10-0.40 m long
            and wide, off the centre line by up to 0.30 m and turned any way, 0.35-0.70 m
            apart (the issue's random boxes: each world sizes its own; forward only)
  steep     5-8 steps, rise U(0.17, 0.21) m, tread U(0.23, 0.27) m (32-42 deg), up or down:
            at and past the steepest a residential code allows (IRC R311.7.5: rise at most
            0.196 m, tread at least 0.254 m; the paper's LiDAR stair, 0.19 / 0.25 m, is one),
            as older buildings have. Not in the mix nor the suite (their figures stay
            comparable): a family to evaluate on, or to mix in (experiments/steep_stairs.py)

`sample` (NumPy) and `randomize.sample_stairs` (JAX) draw from the same `FAMILIES` numbers.
A new family is one `register` call (`register("ramps-ish", Family(...))`, from a script or a
plug-in module named in `$MJX_FLIPPER_PLUGINS`): train, eval, drive and the Gym env then take
its name. A new mix, one `register_mix("mix-steep", {"steps": 0.2, ..., "steep": 0.1})`: each
episode picks a member family by its weight, as `mix` does.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from terrains import shapes
from terrains import stairs as stairs_lib

# A single step's tread is the length of its top landing; only its rise matters.
SINGLE_STEP_TREAD = 0.3


@dataclasses.dataclass(frozen=True)
class Family:
  """A stair distribution: steps uniform in [steps[0], steps[1]], rise and tread uniform (m),
  direction uniform over `directions` (or the training schedule's, where both are allowed)."""

  steps: tuple[int, int]
  rise: tuple[float, float]
  tread: tuple[float, float]
  directions: tuple[stairs_lib.Direction, ...] = stairs_lib.DIRECTIONS
  kind: str = "stair"  # `terrains.shapes.KINDS`: how steps / rise / tread become boxes.
  slope_deg: tuple[float, float] | None = None  # A ramp's angle, uniform; tread = rise / tan.


FAMILIES: dict[str, Family] = {
    "steps": Family((1, 1), (0.05, 0.50), (SINGLE_STEP_TREAD,) * 2, ("climb",)),
    "drops": Family((1, 1), (0.10, 0.35), (SINGLE_STEP_TREAD,) * 2, ("descend",)),
    "kerbs": Family((2, 3), (0.10, 0.30), (0.25, 0.50)),
    "building": Family((5, 10), (0.14, 0.20), (0.24, 0.32)),
    "random": Family((stairs_lib.RANDOM_STEPS,) * 2, stairs_lib.RANDOM_RISE,
                     stairs_lib.RANDOM_TREAD),
    "ledges": Family((1, 1), (0.30, 0.40), (SINGLE_STEP_TREAD,) * 2, ("climb",)),
    # Not stairs: boxes turned or spaced apart (`terrains.shapes`).
    "gaps": Family((1, 1), (0.25, 0.35), (0.10, 0.40), ("climb",), kind="gap"),
    "ramps": Family((1, 1), (0.30, 0.50), (0.0, 0.0), kind="ramp", slope_deg=(10.0, 35.0)),
    "rubble": Family((4, 8), (0.08, 0.15), (0.35, 0.70), ("climb",), kind="rubble"),
    "blocks": Family((4, 8), (0.10, 0.15), (0.35, 0.70), ("climb",), kind="blocks"),
    # Last: the held-out stream is seeded by a family's place here, so those before keep theirs.
    "steep": Family((5, 8), (0.17, 0.21), (0.23, 0.27)),
}
# The deployable mix, close to the held-out suite's nine (family, direction) cells (steps 1,
# ledges 1, drops 1, kerbs 2, building 2, random 2), with drops and random weighted down
# (every pose passes drops; random's steep half nothing passes). `ledges` is in because on
# the other families one fixed pose (20/0 or 40/0) is within 0.04 of the oracle (the
# capability map: raised front flippers climb every kerb and building stair, every pose
# descends): single steps just past the fixed poses' reach are where flipper control pays.
# `random` stays in: its treads, shorter than the flippers, make ridged slopes, the regime
# where flat flippers beat raised ones. Weights sum to 1.
MIX: dict[str, float] = {"steps": 0.25, "ledges": 0.1, "kerbs": 0.2, "building": 0.2,
                         "drops": 0.1, "random": 0.15}
SUITE = tuple(MIX)  # The held-out suite's families.
MIXES: dict[str, dict[str, float]] = {"mix": MIX}  # Training distributions over families.


def register(name: str, family: Family) -> None:
  """Adds a terrain family under `name` (a new name: a family is never redefined)."""
  if name in names() or not name or not isinstance(family, Family):
    raise ValueError(f"terrain family {name!r}: a new name and a Family are needed")
  lo, hi = family.steps
  if family.kind not in shapes.KINDS:
    raise ValueError(f"terrain family {name!r}: kind must be one of {', '.join(shapes.KINDS)}")
  if not (1 <= lo <= hi and 0 <= family.rise[0] <= family.rise[1]
          and (0 < family.tread[0] <= family.tread[1] or family.slope_deg) and family.directions
          and set(family.directions) <= set(stairs_lib.DIRECTIONS)):
    raise ValueError(f"terrain family {name!r}: steps, rise, tread need 1 <= low <= high "
                     f"(tread > 0), directions from {stairs_lib.DIRECTIONS}")
  FAMILIES[name] = family


def register_mix(name: str, weights: dict[str, float]) -> None:
  """Adds a mix under `name` (a new name): each episode draws family f with probability
  weights[f] / sum(weights), f a family's name (not a mix)."""
  if name in names() or not name or not isinstance(weights, dict) or not weights:
    raise ValueError(f"terrain mix {name!r}: a new name and a dict of family weights are needed")
  if unknown := [f for f in weights if f not in FAMILIES]:
    raise ValueError(f"terrain mix {name!r}: no family {', '.join(map(repr, unknown))}")
  if not all(isinstance(w, (int, float)) and 0 < w < np.inf for w in weights.values()):
    raise ValueError(f"terrain mix {name!r}: every weight must be a finite number > 0")
  MIXES[name] = {f: float(w) for f, w in weights.items()}


def names() -> tuple[str, ...]:
  """Every family's name and every mix's ("mix" and registered ones)."""
  return (*FAMILIES, *MIXES)


def members(name: str) -> dict[str, float]:
  """The families a family or mix `name` draws from, with their weights ({name: 1} for a
  family)."""
  return MIXES.get(name, {name: 1.0})


def n_boxes(name: str) -> int:
  """Boxes a world needs for every stair of family or mix `name`."""
  return max(stairs_lib.RANDOM_STEPS, *(FAMILIES[m].steps[1] for m in members(name)))


def sample(name: str, rng: np.random.Generator, direction: stairs_lib.Direction | None = None,
           n_boxes_: int | None = None) -> stairs_lib.Stair:
  """One stair of family `name`, deterministic for `rng`; `direction` None draws one of the
  family's; a mix first picks a member family by its weight (among those that go
  `direction`). Raises ValueError for a direction the family does not have."""
  if name in MIXES:
    weights = {f: w for f, w in MIXES[name].items()
               if direction is None or direction in FAMILIES[f].directions}
    if not weights:
      raise ValueError(f"mix {name!r} has no family that goes {direction}")
    w = np.array(list(weights.values()))
    return sample(list(weights)[int(rng.choice(len(w), p=w / w.sum()))], rng, direction,
                  n_boxes_ or n_boxes(name))
  fam = FAMILIES[name]
  if direction is None:
    direction = fam.directions[int(rng.integers(len(fam.directions)))]
  elif direction not in fam.directions:
    raise ValueError(f"family {name!r} has no {direction} (only {', '.join(fam.directions)})")
  steps = int(rng.integers(fam.steps[0], fam.steps[1] + 1))
  rise = float(rng.uniform(*fam.rise))
  tread = float(rng.uniform(*fam.tread))
  if fam.slope_deg is not None:
    tread = rise / float(np.tan(np.deg2rad(rng.uniform(*fam.slope_deg))))
  if fam.kind == "stair":
    return stairs_lib.stairs(steps, rise, tread, direction, n_boxes=n_boxes_ or n_boxes(name))
  return stairs_lib.terrain(fam.kind, steps, rise, tread, direction,
                            seed=int(rng.integers(2 ** 31 - 1)), n_boxes=n_boxes_ or n_boxes(name))
