"""Flipper controllers for C MuJoCo runs: the learned table, or flippers held fixed.

`TableController` takes decisions exactly when `learner.tick` would (every
`decision_distance` m of travel or after `decision_timeout` s), reads the state with the same
`StateSpec`, and picks the action with the highest Q (or samples eq. 2 with `greedy=False`).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from mjx_flipper import learner, measure, qlearning, sim, spec


@dataclasses.dataclass
class TableController:
  q: np.ndarray  # (n_states, 25)
  state_spec: spec.StateSpec
  cfg: learner.EnvConfig = learner.EnvConfig()
  greedy: bool = True
  seed: int = 0
  speed: float = 0.3
  yaw_rate: float = 0.0

  def __post_init__(self):
    self.rng = np.random.default_rng(self.seed)
    self.last_pos = None
    self.last_t = 0.0
    self.front = self.rear = 0.0
    self.decisions: list[tuple[float, int, int]] = []  # (t, state, action)

  def decide(self, meas: measure.Measurement) -> int:
    moved_forward = self.last_pos is not None and meas.pos[0] - self.last_pos[0] > 0
    s = int(self.state_spec.index(jnp.asarray(meas.ranges)[None], jnp.asarray([meas.roll]),
                                  jnp.asarray([meas.pitch]), jnp.asarray([moved_forward]))[0])
    row = self.q[s]
    if self.greedy:
      a = int(np.argmax(row))  # Ties: the first, as jnp.argmax in `learner.tick`.
    else:
      p = np.asarray(qlearning.boltzmann_probs(jnp.asarray(row), self.cfg.q.temperature))
      a = int(self.rng.choice(len(row), p=p / p.sum()))
    return s, a

  def __call__(self, t: float, meas: measure.Measurement) -> sim.Command:
    # The learner's first decision comes one control tick after a reset, flippers at 0/0.
    first_due = self.last_pos is None and t >= self.cfg.control_dt - 1e-9
    if first_due or (self.last_pos is not None and (
        np.linalg.norm(meas.pos[:2] - self.last_pos[:2]) >= self.cfg.decision_distance
        or t - self.last_t >= self.cfg.decision_timeout - 1e-9)):
      s, a = self.decide(meas)
      self.decisions.append((t, s, a))
      f, r = spec.action_angles(jnp.asarray(a))
      self.front, self.rear = float(f), float(r)
      self.last_pos, self.last_t = np.array(meas.pos), t
    return sim.Command(self.front, self.rear, self.speed, self.yaw_rate)
