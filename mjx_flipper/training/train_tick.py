"""The trainer's tick: the task (`task`) and an agent (`agents`, a static argument) meet here
and only here.

Each control tick, after a physics backend (`mjx_backend`, `cpu_backend`) stepped the worlds:
the task closes each deciding env's transition, the agent learns from the batch (the tabular
ones in one masked, averaged scatter) and picks the deciding envs' next actions, and the envs
whose episode ended get a freshly sampled stair (`randomize.sample_stairs`, which follows the
Table I schedule). The run's key is split for the agent's noise and the stair sampler: the
agent's state holds no key, so an agent cannot shift the worlds a run draws.
Everything here is written for a batch of n envs (leading axis) and is jittable.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from mjx_flipper import agents
from mjx_flipper.core import distributed, measure, randomize, spec, task


class Counters(NamedTuple):
  """Totals over the run (int32 scalars)."""

  episodes: jax.Array  # completed episodes
  successes: jax.Array
  tips: jax.Array
  bad_resets: jax.Array  # envs reset for a NaN/inf or exploded state
  decisions: jax.Array
  ticks: jax.Array


class TrainState(NamedTuple):
  """Everything learning carries between ticks: the agent's state (a pytree only the agent
  reads), the run's key (agent noise and stair draws) and the run's counters."""

  agent: object
  key: jax.Array
  counters: Counters


def init_train_state(cfg: task.EnvConfig, agent, key, n_envs: int = 1) -> TrainState:
  zero = lambda: jnp.zeros((), jnp.int32)  # One buffer each: the train state is donated.
  # The agent's own key is folded off, so that the run's stream is `key` itself.
  return TrainState(agents.init_state(agent, jax.random.fold_in(key, 1), cfg.state.n_states,
                                           spec.N_ACTIONS, n_envs),
                    key,
                    Counters(*(zero() for _ in Counters._fields)))


def with_table(agent, train: TrainState, table) -> TrainState:
  """`train` with the agent's table set to `table` (a transfer start, an evaluated snapshot)."""
  return train._replace(agent=agent.with_table(train.agent, table))


def transfer(agent, train: TrainState, table_source, tau: float) -> TrainState:
  """Eq. 7, Q_t + tau * Q_s: the start of training on a new terrain from a learned table
  (n_states, n_actions)."""
  return with_table(agent, train, agent.table(train.agent) + tau * table_source)


def tick(cfg: task.EnvConfig, agent, train: TrainState, env: task.EnvState,
         meas: measure.Measurement, finite, shard: distributed.Shard = distributed.Shard()
         ) -> tuple[TrainState, task.EnvState, task.Episodes, jax.Array]:
  """Advances task and agent by one control tick, after the physics has been stepped.

  Args:
    agent: an agent of `mjx_flipper.agents` (static: hashable, no arrays).
    meas: the sensors after this tick's physics, each with leading axis (n,).
    finite: (n,) bool, False where the physics state is NaN/inf or exploded.

  Returns:
    (train, env, episodes, reset): `reset` (n,) flags the envs whose world must be reset; their
    `env.stair` already holds the new stair and the rest of their env state is fresh.
  """
  n = env.action.shape[0]
  state, key, c = train
  env, tr = task.tick(cfg, env, meas, finite)
  a_prev = jnp.maximum(env.action, 0)
  if cfg.learn:
    state = agent.learn(state, env.state, a_prev, tr, c.episodes, shard)
  key, k_act, k_stair = jax.random.split(key, 3)
  new_action = agent.act(state, tr.obs, k_act, c.episodes, cfg.greedy, shard)
  episodes = task.episodes_of(env, tr)
  new_stairs = jax.tree.map(lambda x: shard.local(x, n),
                            randomize.sample_stairs(cfg, k_stair, shard.n_global(n), c.episodes))
  env_next = task.reset(task.decide(env, tr, meas, new_action), tr.done, new_stairs, meas.pos)
  count = lambda x: shard.total(jnp.sum(x).astype(jnp.int32))
  counters = Counters(
      c.episodes + count(tr.done), c.successes + count(tr.success), c.tips + count(tr.tipped),
      c.bad_resets + count(tr.bad), c.decisions + count(tr.learn), c.ticks + 1)
  return TrainState(state, key, counters), env_next, episodes, tr.done
