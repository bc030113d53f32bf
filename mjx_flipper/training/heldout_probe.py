"""The in-training probe: greedy success of the run's policy on a small fixed set of the
held-out suite's stairs (`evaluation.heldout`), run in the training backend itself with
learning off. `train` logs it as the learning curve (heldout.csv, the held-out stream) and
scores a population's members with it on the validation stream."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from mjx_flipper.core import randomize
from mjx_flipper.evaluation.heldout import HELDOUT_STREAM, probe_families, stair_of, stairs
from mjx_flipper.training import backends


class Probe:
  """Greedy success of a table on a small fixed set of stairs, in the run's own backend with
  learning off: the learning curve `train` logs to heldout.csv (the held-out stream), or a
  population's members scored on the validation stream (`stream=VALIDATION_STREAM`, an
  `agent` of `agents.population`: its members side by side, `members_passed`)."""

  def __init__(self, cfg, backend_name: str, n_per_cell: int, seed: int = 0,
               threads=None, impl=None, agent=None, stream: int = HELDOUT_STREAM):
    self.rows = stairs(n_per_cell, seed, probe_families(cfg.terrain), stream)
    self.n = len(self.rows)
    self.size = getattr(agent, "size", 1)
    self.cfg = dataclasses.replace(cfg, learn=False, greedy=True, schedule="mixed")
    # Each member's share of the worlds (`Population.member_of`) runs every row once.
    self.stairs = randomize.stairs_of([stair_of(r) for r in self.rows] * self.size)
    self.backend = backends.make_backend(self.cfg, backend_name, self.n * self.size, threads,
                                         1, impl, agent=agent)

  def success(self, q) -> float:
    """Share of the stairs whose first episode under greedy `q` succeeded."""
    return float(np.mean(self.passed(q)))

  def agent_success(self, agent, agent_state) -> float:
    """`success` of what `agent` (the run's, one member) deploys from `agent_state`."""
    if hasattr(agent, "table"):
      return self.success(agent.table(agent_state))
    return float(np.mean(self.members_passed(agent.with_envs(agent_state, self.n))[0]))

  def passed(self, q) -> np.ndarray:
    """(n,) bool: whether each stair's first episode under greedy `q` succeeded."""
    agent = self.backend.agent
    state = agent.init(jax.random.PRNGKey(0), q.shape[0], q.shape[1])
    return self.members_passed(agent.with_table(state, jnp.asarray(q)))[0]

  def members_passed(self, agent_state) -> np.ndarray:
    """(size, n) bool: each member's pass of each stair (a copy of `agent_state` runs)."""

    carry = self.backend.init(jax.random.PRNGKey(0), self.stairs)
    # A copy on the probe's devices: the backends donate their carry, which must not take
    # the training state.
    put = lambda new, old: (jax.device_put(jnp.array(np.asarray(new)), old.sharding)
                            if hasattr(old, "sharding") else jnp.array(np.asarray(new)))
    state = jax.tree.map(put, agent_state, carry.train.agent)
    carry = carry._replace(train=carry.train._replace(agent=state))
    first = np.full(self.n * self.size, -1)
    limit = int(self.cfg.episode_time / self.cfg.control_dt) + 2
    ticks = 0
    while (first < 0).any() and ticks < limit:
      carry, ep = self.backend.run(carry, 50)
      ticks += 50
      done, succ = np.asarray(ep.done), np.asarray(ep.success)
      for t in range(done.shape[0]):
        new = (first < 0) & done[t]
        first[new] = succ[t][new]
    return (first == 1).reshape(self.size, self.n)
