"""Flipper controllers for C MuJoCo runs: the learned table, or flippers held fixed.

`TableController` takes its decisions with the learner's own rule (`task.tick`: every
`decision_distance` m of travel, after `decision_timeout` s, at a tip-over), reads the state
with the same `StateSpec`, and picks the action with the highest Q (or samples eq. 2 with
`greedy=False`).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

import mjx_flipper
from mjx_flipper import agents, measure, sim, spec, task


@dataclasses.dataclass
class TableController:
  q: np.ndarray  # (n_states, 25), or a `checkpoint.SparseTable`
  state_spec: spec.StateSpec
  cfg: task.EnvConfig = task.EnvConfig()
  greedy: bool = True
  seed: int = 0
  speed: float = mjx_flipper.DRIVE_SPEED
  yaw_rate: float = 0.0
  temperature: float | None = None  # Of eq. 2 where not greedy (None: the paper's T).

  def __post_init__(self):
    self.rng = np.random.default_rng(self.seed)
    self.cfg = dataclasses.replace(self.cfg, state=self.state_spec)
    self.task = None
    self.front = self.rear = 0.0
    self.decisions: list[tuple[float, int, int]] = []  # (t, state, action)

  def pick(self, s: int) -> int:
    return agents.pick_action(self.q[s], self.greedy, self.rng, self.temperature)

  def __call__(self, t: float, meas: measure.Measurement) -> sim.Command:
    batched = measure.Measurement(*(jnp.asarray(np.asarray(x, np.float32))[None] for x in meas))
    if self.task is None:  # At the reset: no decision yet, flippers to 0/0 for one tick.
      self.task = task.init_env_state(_NO_GOAL, batched.pos)
    else:
      # The task's own decision rule (`task.tick`); this controller has no stair, so only
      # tip-over and the time limit end its episode (the simulation stops at a goal).
      ts, tr = task.jit_tick(self.cfg, self.task, batched, jnp.ones((1,), bool))
      if bool(tr.decide[0]):
        s = int(tr.s_next[0])
        a = self.pick(s)
        self.decisions.append((t, s, a))
        ts = task.jit_decide(ts, tr, batched, jnp.array([a], jnp.int32))
        f, r = spec.action_angles(jnp.asarray(a))
        self.front, self.rear = float(f), float(r)
      self.task = ts
    return sim.Command(self.front, self.rear, self.speed, self.yaw_rate)


_NO_GOAL = task.Stairs(jnp.array([2]), jnp.array([0.0]), jnp.array([1e6]),  # Goal 1e6 m.
                       jnp.array([task.CLIMB]), jnp.array([0]), jnp.array([0]))
