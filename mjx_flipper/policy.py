"""Flipper controllers for C MuJoCo runs: the learned table, or flippers held fixed.

`TableController` takes its decisions with the learner's own rule (`learner.task_tick`: every
`decision_distance` m of travel, after `decision_timeout` s, at a tip-over), reads the state
with the same `StateSpec`, and picks the action with the highest Q (or samples eq. 2 with
`greedy=False`).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from mjx_flipper import learner, measure, qlearning, sim, spec


@dataclasses.dataclass
class TableController:
  q: np.ndarray  # (n_states, 25), or a `checkpoint.SparseTable`
  state_spec: spec.StateSpec
  cfg: learner.EnvConfig = learner.EnvConfig()
  greedy: bool = True
  seed: int = 0
  speed: float = 0.3
  yaw_rate: float = 0.0

  def __post_init__(self):
    self.rng = np.random.default_rng(self.seed)
    self.cfg = dataclasses.replace(self.cfg, state=self.state_spec)
    self.task = None
    self.front = self.rear = 0.0
    self.decisions: list[tuple[float, int, int]] = []  # (t, state, action)

  def pick(self, s: int) -> int:
    """The action for state `s`: highest Q (ties: the first, as `learner.tick`) or eq. 2."""
    row = np.asarray(self.q[s])
    if self.greedy:
      return int(np.argmax(row))
    p = np.asarray(qlearning.boltzmann_probs(jnp.asarray(row), self.cfg.q.temperature))
    return int(self.rng.choice(len(row), p=p / p.sum()))

  def __call__(self, t: float, meas: measure.Measurement) -> sim.Command:
    batched = measure.Measurement(*(jnp.asarray(np.asarray(x, np.float32))[None] for x in meas))
    if self.task is None:  # At the reset: no decision yet, flippers to 0/0 for one tick.
      self.task = learner.init_env_state(_NO_GOAL, batched.pos)
    else:
      # The learner's own decision rule (`learner.task_tick`); this controller has no stair,
      # so only tip-over and the time limit end its episode (the simulation stops at a goal).
      task, tr = _task_tick(self.cfg, self.task, batched, jnp.ones((1,), bool))
      if bool(tr.decide[0]):
        s = int(tr.s_next[0])
        a = self.pick(s)
        self.decisions.append((t, s, a))
        task = _task_decide(task, tr, batched, jnp.array([a], jnp.int32))
        f, r = spec.action_angles(jnp.asarray(a))
        self.front, self.rear = float(f), float(r)
      self.task = task
    return sim.Command(self.front, self.rear, self.speed, self.yaw_rate)


_NO_GOAL = learner.Stairs(jnp.array([2]), jnp.array([0.0]), jnp.array([1e6]),  # Goal 1e6 m.
                          jnp.array([learner.CLIMB]))
_task_tick = jax.jit(learner.task_tick, static_argnums=0)
_task_decide = jax.jit(learner.task_decide)
