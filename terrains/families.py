"""Terrain families: the distributions of stairs that train and evaluate a table.

Every family is a distribution over terrains of one kind (`terrains.shapes`: stairs, gaps,
ramps, rubble, blocks; steps, rise, tread, direction), so one compiled world serves them all:
only the boxes' positions, orientations and (blocks) sizes change. A rescue robot
meets kerbs, single ledges, building stairs and drop-offs; the paper trained and evaluated on
its `random` stairs, kept for the reproduction.

  steps     one step up, rise U(0.05, 0.50) m: past what any fixed pose climbs (0.34 m);
            which pose climbs depends on the height (flat to 0.26 m, 40/-40 to 0.34 m)
  drops     one step down, rise U(0.10, 0.35) m (the descent of `steps`)
  kerbs     2-3 steps, rise U(0.10, 0.30) m, tread U(0.25, 0.50) m, up or down
  building  5-10 steps, rise U(0.14, 0.20) m, tread U(0.24, 0.32) m (building-code range),
            up or down
  random    the paper's: 5 steps, rise U(0, 0.3) m, tread U(0.15, 0.2) m, up or down
  ledges    one step up, rise U(0.30, 0.40) m: on physics v3 the band where only the scripted
            flipper sequence climbed (to 0.41 m); on physics v4, the default, mostly past the
            robot (40/-40 climbs to 0.28-0.34 m, the sequence to 0.30-0.31 m)
  mix       the stair families above in `MIX` proportions: the default for a table meant to
            be deployed (another mix of families is one `register_mix` call)
  gaps      a ditch 0.10-0.40 m wide, 0.25-0.35 m deep, between two platforms (forward only)
  ramps     a slope of 10-35 deg, 0.30-0.50 m high, up to a landing or down from one
  rubble    4-8 ridges across the lane, 0.03 m to 0.08-0.15 m high, 0.35-0.70 m apart
            (45 deg faces; forward only)
  blocks    4-8 fixed blocks of debris, each 0.03 m to 0.10-0.15 m high and 0.10-0.40 m long
            and wide, off the centre line by up to 0.30 m and turned any way, 0.35-0.70 m
            apart (random debris: each world sizes its own; forward only)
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
# descends): single steps just past the fixed poses' reach are where flipper control paid on
# physics v3; on v4 the steps' own pose (rear down past 0.26 m) is where it pays.
# `random` stays in: its treads, shorter than the flippers, make ridged slopes, the regime
# where flat flippers beat raised ones. Weights sum to 1.
MIX: dict[str, float] = {"steps": 0.25, "ledges": 0.1, "kerbs": 0.2, "building": 0.2,
                         "drops": 0.1, "random": 0.15}
SUITE = tuple(MIX)  # The held-out suite's families.
MIXES: dict[str, dict[str, float]] = {"mix": MIX}  # Training distributions over families.
BUILTIN = tuple(FAMILIES)  # Before any plug-in registers: their order is fixed.


# Names the commands give other meanings (presets, the LiDAR stair, the held-out suite).
RESERVED = ("single-step", "multi-step", "lidar", "heldout", "paper")
# Physical bounds of a family, checked when it is registered. A flight of stairs has at most
# 20 risers (IBC 1011.8: 3.66 m between landings, 0.18 m a riser); a world holds one box per
# step. Rises past 1 m are walls to a robot whose flippers reach 0.4 m; a ramp past 60 deg is
# one too, and one of 0 deg has no run (rise / tan 0).
MAX_STEPS = 20
MAX_RISE = 1.0
MAX_TREAD = 5.0
SLOPE_DEG = (0.0, 60.0)


def _check_family(name, family: Family) -> None:
  def bad(what):
    raise ValueError(f"terrain family {name!r}: {what}")

  def number_range(field, lo_ok, hi_ok, positive=False):
    v = getattr(family, field)
    if not (isinstance(v, tuple) and len(v) == 2 and all(
        isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(x) for x in v)):
      bad(f"{field} must be a (low, high) pair of finite numbers, got {v!r}")
    lo, hi = v
    if not (lo <= hi and lo >= lo_ok and hi <= hi_ok and (lo > 0 or not positive)):
      bad(f"{field} must be within [{lo_ok}, {hi_ok}]{' and above 0' if positive else ''} "
          f"with low <= high, got {v!r}")

  if family.kind not in shapes.KINDS:
    bad(f"kind must be one of {', '.join(shapes.KINDS)}")
  steps = family.steps
  if not (isinstance(steps, tuple) and len(steps) == 2 and all(
      isinstance(x, int) and not isinstance(x, bool) for x in steps)
          and 1 <= steps[0] <= steps[1] <= MAX_STEPS):
    bad(f"steps must be a (low, high) pair of integers, 1 <= low <= high <= {MAX_STEPS}, got "
        f"{steps!r}")
  number_range("rise", 0.0, MAX_RISE)
  if family.slope_deg is not None:
    number_range("slope_deg", *SLOPE_DEG, positive=True)
    if family.slope_deg[1] >= SLOPE_DEG[1]:
      bad(f"slope_deg must stay below {SLOPE_DEG[1]} deg, got {family.slope_deg!r}")
  else:
    number_range("tread", 0.0, MAX_TREAD, positive=True)
  if not (isinstance(family.directions, tuple) and family.directions
          and set(family.directions) <= set(stairs_lib.DIRECTIONS)):
    bad(f"directions must be a tuple from {stairs_lib.DIRECTIONS}, got {family.directions!r}")


def _check_name(what: str, name) -> None:
  if not isinstance(name, str) or not name.strip() or name in RESERVED or name in names():
    raise ValueError(f"terrain {what} {name!r}: a new name is needed (a non-empty string, not "
                     f"one of {', '.join(RESERVED + names())})")


def register(name: str, family: Family) -> None:
  """Adds a terrain family under `name` (a new name: a family is never redefined), checked
  against physical bounds (ValueError naming the family and the field)."""
  _check_name("family", name)
  if not isinstance(family, Family):
    raise ValueError(f"terrain family {name!r}: a Family is needed, got {type(family).__name__}")
  _check_family(name, family)
  FAMILIES[name] = family


# A family drawn less often than this in a mix would never show in training.
MIN_SHARE = 1e-6


def register_mix(name: str, weights: dict[str, float]) -> None:
  """Adds a mix under `name` (a new name): each episode draws family f with probability
  weights[f] / sum(weights), f a family's name (not a mix)."""
  _check_name("mix", name)
  if not isinstance(weights, dict) or not weights:
    raise ValueError(f"terrain mix {name!r}: a dict of family weights is needed")
  if unknown := [f for f in weights if f not in FAMILIES]:
    raise ValueError(f"terrain mix {name!r}: no family {', '.join(map(repr, unknown))}")
  if not all(isinstance(w, (int, float)) and not isinstance(w, bool) and 0 < w < np.inf
             for w in weights.values()):
    raise ValueError(f"terrain mix {name!r}: every weight must be a finite number > 0")
  total = float(sum(float(w) for w in weights.values()))
  shares = {f: float(w) / total for f, w in weights.items()} if np.isfinite(total) else None
  if shares is None or min(shares.values()) < MIN_SHARE:
    raise ValueError(f"terrain mix {name!r}: each weight must be at least {MIN_SHARE:g} of "
                     "their sum, and the sum finite (else a family is never drawn)")
  MIXES[name] = {f: float(w) for f, w in weights.items()}


def stream_key(name: str) -> int:
  """A family's place in seed streams (the held-out suite's, the validation stream's): its
  index among the built-in families, or for a registered one a number from its name alone,
  so that its stairs do not depend on which plug-ins registered before it."""
  if name in BUILTIN:
    return BUILTIN.index(name)
  import zlib
  return 1000 + zlib.crc32(name.encode())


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
