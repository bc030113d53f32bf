"""The coarse-grained state of the method and the 25 flipper actions.

State: each chosen rangefinder is binned (horizontal ones into 4 distance levels, tilted ones
into 2), roll and pitch into 9 bins over +-90 deg, plus one bit "the GPS moved forward since
the last decision". The digits are combined by mixed radix into one integer state index.
Two optional features go beyond the paper (off in its spec): the pitch change since the last
decision (a pitch rate over one decision interval: is the nose rising, level or falling), and
the flipper pose held since the last decision (the last action; 0/0 before the first).
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np

from mjx_flipper.core import robot

# Flipper angles of the method (deg, + = tip raised); an action is a (front, rear) pair.
FLIPPER_ANGLES = (40.0, 20.0, 0.0, -20.0, -40.0)
N_ACTIONS = len(FLIPPER_ANGLES) ** 2  # 25


def action_angles(action):
  """Front and rear flipper targets (deg) of action indices (...,) -> ((...,), (...,))."""
  angles = jnp.asarray(FLIPPER_ANGLES)
  n = len(FLIPPER_ANGLES)
  return angles[action // n], angles[action % n]


def action_of(front_deg: float, rear_deg: float) -> int:
  """The action index of a (front, rear) pair of the method's angles."""
  n = len(FLIPPER_ANGLES)
  return FLIPPER_ANGLES.index(front_deg) * n + FLIPPER_ANGLES.index(rear_deg)


@dataclasses.dataclass(frozen=True)
class StateSpec:
  """How measurements become a state index. The default is the paper's full spec.

  Attributes:
    rangefinders: indices into `robot.RANGEFINDERS` that are part of the state.
    horizontal_edges: bin edges (m) of horizontal rangefinders: <0.3, <0.6, <1.0, >=1.0.
    tilted_edges: bin edges (m) of the 15 deg up / 30 deg down rangefinders: <1, >=1.
    attitude_edges: bin edges (deg) for roll and pitch: 9 bins of 20 deg over +-90.
    gps: whether the "moved forward since last decision" bit is part of the state.
    roll_edges: bin edges (deg) for roll alone; None: `attitude_edges` (the paper).
    pitch_change_edges: bin edges (deg) of the pitch change since the last decision; ()
      leaves it out (the paper).
    last_action: whether the flipper pose held since the last decision (25 values) is part
      of the state.
  """

  rangefinders: tuple[int, ...] = tuple(range(len(robot.RANGEFINDERS)))
  horizontal_edges: tuple[float, ...] = (0.3, 0.6, 1.0)
  tilted_edges: tuple[float, ...] = (1.0,)
  attitude_edges: tuple[float, ...] = (-70.0, -50.0, -30.0, -10.0, 10.0, 30.0, 50.0, 70.0)
  gps: bool = True
  roll_edges: tuple[float, ...] | None = None
  pitch_change_edges: tuple[float, ...] = ()
  last_action: bool = False

  @property
  def _roll_edges(self) -> tuple[float, ...]:
    return self.attitude_edges if self.roll_edges is None else self.roll_edges

  def _range_edges(self, i: int) -> tuple[float, ...]:
    return self.horizontal_edges if i in robot.HORIZONTAL_RANGEFINDERS else self.tilted_edges

  @property
  def radices(self) -> tuple[int, ...]:
    r = [len(self._range_edges(i)) + 1 for i in self.rangefinders]
    r += [len(self._roll_edges) + 1, len(self.attitude_edges) + 1]
    r += [2] if self.gps else []
    r += [len(self.pitch_change_edges) + 1] if self.pitch_change_edges else []
    return tuple(r + ([N_ACTIONS] if self.last_action else []))

  @property
  def n_states(self) -> int:
    return math.prod(self.radices)

  def table_bytes(self, itemsize: int = 4) -> int:
    return self.n_states * N_ACTIONS * itemsize

  def describe(self) -> str:
    return (f"Q-table {self.n_states:,} states x {N_ACTIONS} actions = "
            f"{self.table_bytes() / 2**20:,.1f} MiB (float32)")

  def digits(self, ranges, roll, pitch, moved_forward, pitch_change=None, last_action=None):
    """Per-feature bins (..., n_features) of a measurement; see class docstring.

    Args:
      ranges: (..., 12) m. roll, pitch: (...,) deg. moved_forward: (...,) bool.
      pitch_change: (...,) deg since the last decision; None: 0 (no decision yet).
      last_action: (...,) int32 action held since the last decision; None: the 0/0 pose
        the flippers hold before the first decision.
    """
    cols = [jnp.searchsorted(jnp.asarray(self._range_edges(i)), ranges[..., i], side="right")
            for i in self.rangefinders]
    att = jnp.asarray(self.attitude_edges)
    cols += [jnp.searchsorted(jnp.asarray(self._roll_edges), roll, side="right"),
             jnp.searchsorted(att, pitch, side="right")]
    if self.gps:
      cols.append(moved_forward.astype(jnp.int32))
    if self.pitch_change_edges:
      change = jnp.zeros_like(pitch) if pitch_change is None else pitch_change
      cols.append(jnp.searchsorted(jnp.asarray(self.pitch_change_edges), change, side="right"))
    if self.last_action:
      held = jnp.full(jnp.shape(pitch), action_of(0.0, 0.0)) if last_action is None \
          else last_action
      cols.append(held)
    return jnp.stack([jnp.asarray(c, jnp.int32) for c in cols], axis=-1)

  def index(self, ranges, roll, pitch, moved_forward, pitch_change=None, last_action=None):
    """State index (...,) int32: mixed radix of `digits`, first feature most significant."""
    d = self.digits(ranges, roll, pitch, moved_forward, pitch_change, last_action)
    weights = np.cumprod((self.radices[1:] + (1,))[::-1])[::-1]
    return jnp.sum(d * jnp.asarray(weights, jnp.int32), axis=-1).astype(jnp.int32)

  def to_dict(self) -> dict:
    return dataclasses.asdict(self)

  @staticmethod
  def from_dict(d: dict) -> "StateSpec":
    return StateSpec(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


# A small spec for tests and quick CPU runs: two front rangefinders (horizontal and 30 deg
# down, left column), roll, pitch and the GPS bit: 4 * 2 * 9 * 9 * 2 = 1296 states.
TINY = StateSpec(rangefinders=(0, 2))
# Candidates of the learning study beyond the paper's features, on the tiny layout (the
# `tuned` spec of physics v2 and the v3 robot's first study): the pitch change over the last
# decision interval in 5 bins (falling fast / falling / level / rising / rising fast; 6,480
# states), and the held flipper pose (32,400 states).
PITCH_RATE_EDGES = (-8.0, -2.0, 2.0, 8.0)  # deg per decision interval
# A state that sees what a step needs, from what the rays read on the v3 robot
# (front rays at the hull's nose; `experiments/RESULTS.md`, 2026-12-15): the 30 deg down
# ray reads 0.52 m on flat ground, 0.3-0.45 m with a step top ahead, under 0.3 m at the
# face, 1.0 m over a 0.25 m drop and more with the nose up, so it gets edges there instead of
# the paper's single 1 m edge (which cannot tell a step ahead from flat ground); the
# horizontal ray sees only faces above its mount (it misses a 0.25 m step's face).
# Pitch gets 10 deg bins where a climb's phases differ (flat, front on the edge, rearing),
# roll three (stairs are straight; roll only warns of a tip). 4 * 5 * 3 * 8 * 2 = 960 states.
STEP = StateSpec(rangefinders=(0, 2), tilted_edges=(0.3, 0.45, 0.7, 1.5),
                 attitude_edges=(-50.0, -30.0, -10.0, 10.0, 20.0, 30.0, 50.0),
                 roll_edges=(-30.0, 30.0))
# `--state-spec tuned`: what the learning study over the terrain mix ranked best on the
# held-out suite (experiments/RESULTS.md, 2026-12-15): `step`. It climbs the ledges no
# fixed pose climbs, which the tiny layout (the earlier `tuned`) does not learn to.
TUNED = STEP
PRESETS = {"paper": StateSpec(), "tiny": TINY, "step": STEP, "tuned": TUNED,
           # + the left side's down ray: 0.52 m on flat ground, longer while the hull is
           # over a step edge (the front is on the step, the rear not yet): 4,800 states.
           "step-side": dataclasses.replace(STEP, rangefinders=(0, 2, 8)),
           # The study's two features on `tiny` and on `step` (on `step` for the deploy
           # table's LiDAR stall: can the held pose tell a ledge's rear push from a stair?
           # experiments/RESULTS.md, 2026-12-21): 6,480 / 32,400 states on
           # `tiny`, 4,800 / 24,000 on `step`.
           "tiny-pitch-rate": dataclasses.replace(TINY, pitch_change_edges=PITCH_RATE_EDGES),
           "tiny-last-action": dataclasses.replace(TINY, last_action=True),
           "step-pitch-rate": dataclasses.replace(STEP, pitch_change_edges=PITCH_RATE_EDGES),
           "step-last-action": dataclasses.replace(STEP, last_action=True)}
