"""The tabular trainer's tick: the task (`task`) and the paper's agent (`agents.tabular`)
meet here and only here.

Each control tick, after a physics backend (`mjx_backend`, `cpu_backend`) stepped the worlds:
the task closes each deciding env's transition, the agent learns from them in one masked,
averaged scatter and picks the deciding envs' next actions, and the envs whose episode ended
get a freshly sampled stair (`randomize.sample_stairs`, which follows the Table I schedule).
Everything here is written for a batch of n envs (leading axis) and is jittable.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from mjx_flipper import distributed, measure, randomize, spec, task
from mjx_flipper.agents import tabular


class Counters(NamedTuple):
  """Totals over the run (int32 scalars)."""

  episodes: jax.Array  # completed episodes
  successes: jax.Array
  tips: jax.Array
  bad_resets: jax.Array  # envs reset for a NaN/inf or exploded state
  decisions: jax.Array
  ticks: jax.Array


class TrainState(NamedTuple):
  """Everything learning carries between ticks: the agent's state and the run's counters."""

  agent: tabular.AgentState
  counters: Counters

  def with_q(self, q) -> TrainState:
    """The same state with the table `q` (a transfer start, an evaluated snapshot)."""
    return self._replace(agent=self.agent._replace(q=q))


def init_train_state(cfg: task.EnvConfig, key) -> TrainState:
  zero = lambda: jnp.zeros((), jnp.int32)  # One buffer each: the train state is donated.
  return TrainState(tabular.init(cfg.state.n_states, spec.N_ACTIONS, key),
                    Counters(*(zero() for _ in Counters._fields)))


def tick(cfg: task.EnvConfig, train: TrainState, env: task.EnvState, meas: measure.Measurement,
         finite, shard: distributed.Shard = distributed.Shard()
         ) -> tuple[TrainState, task.EnvState, task.Episodes, jax.Array]:
  """Advances task and agent by one control tick, after the physics has been stepped.

  Args:
    meas: the sensors after this tick's physics, each with leading axis (n,).
    finite: (n,) bool, False where the physics state is NaN/inf or exploded.

  Returns:
    (train, env, episodes, reset): `reset` (n,) flags the envs whose world must be reset; their
    `env.stair` already holds the new stair and the rest of their env state is fresh.
  """
  n = env.action.shape[0]
  agent, c = train
  env, tr = task.tick(cfg, env, meas, finite)
  a_prev = jnp.maximum(env.action, 0)
  q = (tabular.learn(cfg.q, agent.q, env.state, a_prev, tr.reward, tr.s_next, tr.terminal,
                     tr.learn, c.episodes, shard) if cfg.learn else agent.q)
  key, k_act, k_stair = jax.random.split(agent.key, 3)
  new_action = tabular.act(cfg.q, q, tr.s_next, k_act, c.episodes, cfg.greedy, shard)
  episodes = task.episodes_of(env, tr)
  new_stairs = jax.tree.map(lambda x: shard.local(x, n),
                            randomize.sample_stairs(cfg, k_stair, shard.n_global(n), c.episodes))
  env_next = task.reset(task.decide(env, tr, meas, new_action), tr.done, new_stairs, meas.pos)
  count = lambda x: shard.total(jnp.sum(x).astype(jnp.int32))
  counters = Counters(
      c.episodes + count(tr.done), c.successes + count(tr.success), c.tips + count(tr.tipped),
      c.bad_resets + count(tr.bad), c.decisions + count(tr.learn), c.ticks + 1)
  return TrainState(tabular.AgentState(q, key), counters), env_next, episodes, tr.done
