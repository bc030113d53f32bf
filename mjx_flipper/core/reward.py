"""The reward of the method (eqs. 3-5), for one transition between two decisions.

All inputs are per env and broadcast; angles in degrees, distances in metres.
"""

from __future__ import annotations

import dataclasses
import typing

import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class RewardConfig:
  forward_reward: float = 0.05  # r(d_m) when the base moved forward ...
  stuck_penalty: float = -10.0  # ... and otherwise.
  min_progress: float = 0.05  # m along +x that count as "moved forward" (the rest is noise).
  roll_limit: float = 45.0  # |roll| beyond is a tip-over: penalty and episode end.
  pitch_limit: float = 68.0
  tip_penalty: float = -10.0
  yaw_tolerance: float = 2.0  # deg of heading change that still count as "no yaw change".
  yaw_reward: float = 0.05  # +0.05 for no yaw change, -0.05 for a change.
  # Pitch change during the flipper move and during the advance, each: -1 for 10-20 deg,
  # -5 for 20-30 deg, -10 for 30 deg and more.
  pitch_change_edges: tuple[float, ...] = (10.0, 20.0, 30.0)
  pitch_change_penalties: tuple[float, ...] = (0.0, -1.0, -5.0, -10.0)
  # Not in the paper (0 reproduces it): added to the reward of the transition that reaches the
  # goal, so that a climb that succeeds is worth more than one that only keeps moving.
  goal_bonus: float = 0.0
  # What config.json and the Gym env accept (`io.schema`): (lowest, highest, why).
  RANGES: typing.ClassVar[dict] = {
      "roll_limit": (1.0, 180.0, "deg of roll that tips the robot over"),
      "pitch_limit": (1.0, 180.0, "deg of pitch that tips the robot over"),
      "yaw_tolerance": (0.0, 180.0, "deg of heading change"),
      "min_progress": (0.0, 5.0, "m of progress between decisions"),
      "pitch_change_edges": (0.0, 360.0, "deg of pitch change"),
  }

  def __post_init__(self):
    # One penalty per band: below the first edge, between each pair, past the last. A shorter
    # list would be indexed past its end, which JAX clamps silently.
    if len(self.pitch_change_penalties) != len(self.pitch_change_edges) + 1:
      raise ValueError(f"pitch_change_penalties needs {len(self.pitch_change_edges) + 1} "
                       f"values for {len(self.pitch_change_edges)} pitch_change_edges, got "
                       f"{len(self.pitch_change_penalties)}")


def tipped(cfg: RewardConfig, roll, pitch):
  """Whether roll or pitch (deg, NumPy or JAX) is past the limits: the episode's tip-over, the
  one rule for the batched task and the C runs."""
  return (abs(roll) > cfg.roll_limit) | (abs(pitch) > cfg.pitch_limit)


def wrap_deg(a):
  return (a + 180.0) % 360.0 - 180.0


def terms(cfg: RewardConfig, progress, roll, pitch, yaw_change, pitch_change_move,
          pitch_change_advance) -> dict:
  """Each reward term of eqs. 3-5; `sum(terms(...).values())` is the reward.

  Args:
    progress: base displacement along +x since the last decision (m).
    roll, pitch: attitude at this decision (deg).
    yaw_change: heading change since the last decision (deg, any wrap).
    pitch_change_move: pitch change while the flippers moved to the chosen angles (deg).
    pitch_change_advance: pitch change from then to this decision (deg).
  """
  def pitch_change_penalty(change):
    level = jnp.searchsorted(jnp.asarray(cfg.pitch_change_edges), jnp.abs(change), side="right")
    return jnp.asarray(cfg.pitch_change_penalties)[level]

  return {
      # Eq. 3: distance moved.
      "distance": jnp.where(progress >= cfg.min_progress, cfg.forward_reward, cfg.stuck_penalty),
      # Eq. 4: attitude limits.
      "roll": jnp.where(jnp.abs(roll) > cfg.roll_limit, cfg.tip_penalty, 0.0),
      "pitch": jnp.where(jnp.abs(pitch) > cfg.pitch_limit, cfg.tip_penalty, 0.0),
      # Eq. 5: keep the heading, and move smoothly.
      "yaw": jnp.where(jnp.abs(wrap_deg(yaw_change)) <= cfg.yaw_tolerance,
                       cfg.yaw_reward, -cfg.yaw_reward),
      "pitch_change_move": pitch_change_penalty(pitch_change_move),
      "pitch_change_advance": pitch_change_penalty(pitch_change_advance),
  }


def total(cfg: RewardConfig, *args) -> jnp.ndarray:
  return sum(terms(cfg, *args).values())
