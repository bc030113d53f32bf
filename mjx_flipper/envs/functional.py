"""The paper's MDP as a functional JAX environment, for learners other than the tabular one.

  env = envs.make_env()                       # task.EnvConfig() unless given
  state = jax.vmap(env.reset)(keys)           # keys (n, 2) -> a batch of n worlds
  state = jax.vmap(env.step)(state, actions)  # actions (n,) int32 in [0, 25)

Written for one world (MuJoCo Playground's `reset(rng) -> state`, `step(state, action) ->
state`, with `obs`, `reward`, `done`, `info` in the state) and batched with `vmap` at the edge.
One step is one decision of the paper: the flippers drive to the action's (front, rear) pair
(`spec.action_angles`) and the tracks advance until the base moved 0.3 m, 3 s passed or the
episode ended (goal, tip-over, 40 s, or a NaN state). The rules are `task.tick`, the
very code the tabular trainer runs; a finished world starts a new stair by itself (`done`
marks the step that ended the episode, `obs` is then the new episode's first).

Physics (`mjx_worlds`): MJX's JAX implementation by default, with the surface-velocity shim
(`surfacevel.py`), on CPU and GPU alike under `jit(vmap(...))`; or MJX-Warp
(`make_env(cfg, impl="warp", num_worlds=N)`), whose worlds share one contact buffer sized for
the N worlds you vmap over (vmap over at most N). C MuJoCo users: `mjx_flipper.envs.gym`
(Gymnasium, same task functions).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from mjx_flipper.core import measure, randomize, spec, task
from mjx_flipper.physics import mjx_worlds

# What the robot senses at a decision: the task's, for one world here (no leading axis).
Observation = task.Observation


class State(NamedTuple):
  """One world between decisions. `task` and the physics fields have a leading axis of 1."""

  data: mjx.Data
  geom_pos: jax.Array  # (1, ngeom, 3): this world's stair boxes
  task: task.EnvState
  key: jax.Array
  episodes: jax.Array  # int32: episodes this world finished (drives the Table I schedule)
  obs: Observation
  reward: jax.Array  # float32: eqs. 3-5 of the decision that ended at this state
  done: jax.Array  # bool: that decision ended the episode (the world has been reset)
  info: dict  # success, tipped, bad, truncated (bool); episode_return, ticks


class Env:
  """`reset(key) -> State` and `step(state, action) -> State` for one world; vmap them."""

  def __init__(self, cfg: task.EnvConfig = task.EnvConfig(), impl: str = "jax",
               num_worlds: int | None = None):
    """`impl`: `jax` or `warp` (`mjx_worlds.IMPLS`); `num_worlds` (warp): the batch you will
    vmap `reset` / `step` over."""
    if impl == "warp" and not num_worlds:
      raise ValueError("impl warp needs num_worlds: the number of worlds you vmap over (they "
                       "share one contact buffer)")
    self.cfg = cfg
    # One world's MJX model and helpers, with a leading world axis of 1 (vmapped by the user).
    self.worlds = mjx_worlds.Worlds(cfg, 1, impl=impl, pooled_worlds=num_worlds)
    self.ids = self.worlds.ids
    self.n_actions = spec.N_ACTIONS

  # -- helpers --------------------------------------------------------------------------------
  def _measure(self, data):
    meas = measure.from_sensordata(data.sensordata, self.ids)
    finite = measure.healthy(data.qpos, data.qvel)
    return meas, finite

  def _observation(self, meas, index, moved_forward) -> Observation:
    return Observation(meas.ranges[0], meas.roll[0], meas.pitch[0], moved_forward[0],
                       meas.flippers[0], index[0].astype(jnp.int32), meas.rates[0])

  def _new_episode(self, key, episodes):
    """(data, geom_pos, task state, obs) of a fresh world on a stair drawn from `key`."""
    stair = randomize.sample_stairs(self.cfg, key, 1, episodes)
    geom_pos = self.worlds.geom_pos(stair)
    data = self.worlds.forward(geom_pos, self.worlds.fresh_data(stair),
                               self.worlds.step_shape(stair))  # Sensors at the start.
    meas, _ = self._measure(data)
    ts = task.init_env_state(stair, meas.pos)
    no = jnp.zeros((1,), bool)
    index = self.cfg.state.index(meas.ranges, meas.roll, meas.pitch, no)
    return data, geom_pos, ts._replace(state=index.astype(jnp.int32)), \
        self._observation(meas, index, no)

  # -- the API -------------------------------------------------------------------------------
  def reset(self, key) -> State:
    key, k_stair = jax.random.split(key)
    zero = jnp.zeros((), jnp.int32)
    data, geom_pos, ts, obs = self._new_episode(k_stair, zero)
    false = jnp.zeros((), bool)
    info = dict(success=false, tipped=false, bad=false, truncated=false,
                episode_return=jnp.zeros(()), ticks=zero)
    return State(data, geom_pos, ts, key, zero, obs, jnp.zeros(()), false, info)

  def step(self, state: State, action) -> State:
    """Runs one decision with `action` (an integer in [0, 25)); auto-resets a finished world.

    Inside jit an action's value cannot raise, so one outside [0, 25) is clipped to it (99 ->
    24, -1 -> 0), never remapped; a float action is refused when traced (its dtype is static).
    """
    if not jnp.issubdtype(jnp.asarray(action).dtype, jnp.integer):
      raise TypeError(f"action must be an integer in [0, {self.n_actions}), got dtype "
                      f"{jnp.asarray(action).dtype}")
    action = jnp.clip(action, 0, self.n_actions - 1)
    cfg = self.cfg
    meas, _ = self._measure(state.data)
    start_x = meas.pos[:, 0]
    start = task.Transition.start(state.task.state, meas)
    action = jnp.asarray(action, jnp.int32).reshape(1)
    ts = task.decide(state.task, start, meas, action)

    def one_tick(carry):
      data, ts, _, ticks = carry
      data = self.worlds.step(state.geom_pos, data, self.worlds.ctrl(ts),
                              self.worlds.step_shape(ts.stair))
      meas, finite = self._measure(data)
      ts, tr = task.tick(cfg, ts, meas, finite)
      return data, ts, tr, ticks + 1

    not_decided = lambda carry: ~carry[2].decide[0]
    no_tr = start._replace(decide=jnp.zeros((1,), bool))
    carry = (state.data, ts, no_tr, jnp.zeros((), jnp.int32))
    if self.worlds.impl == "jax":
      data, ts, tr, ticks = jax.lax.while_loop(not_decided, one_tick, carry)
    else:
      # A while loop under the user's vmap carries every leaf batched, which Warp's contact
      # pool (one buffer for all worlds) cannot be: run the most ticks a decision can take
      # and hold each world once it decided. Under vmap a while loop runs as long as its
      # slowest world anyway, which over many worlds is about this bound.
      def tick_or_hold(_, carry):
        new = one_tick(carry)
        hold = ~not_decided(carry)
        data = self.worlds.pick(hold.reshape(1), carry[0], new[0])  # Pool: the new step's.
        keep = lambda a, b: jax.tree.map(lambda x, y: jnp.where(hold, x, y), a, b)
        return (data, *keep(carry[1:], new[1:]))

      most = int(np.ceil(cfg.decision_timeout / cfg.control_dt)) + 1
      data, ts, tr, ticks = jax.lax.fori_loop(0, most, tick_or_hold, carry)
    meas, _ = self._measure(data)
    episode_return = ts.episode_return[0]
    obs = self._observation(meas, tr.s_next, meas.pos[:, 0] > start_x)
    ts = ts._replace(state=tr.s_next)
    done = tr.done[0]
    info = dict(success=tr.success[0], tipped=tr.tipped[0], bad=tr.bad[0],
                truncated=done & ~tr.terminal[0] & ~tr.bad[0],
                episode_return=episode_return, ticks=ticks)
    reward = jnp.where(tr.bad[0], 0.0, tr.reward[0])  # A NaN state teaches nothing.
    episodes = state.episodes + done.astype(jnp.int32)
    key, k_stair = jax.random.split(state.key)
    fresh = self._new_episode(k_stair, episodes)
    pick = lambda new, old: jax.tree.map(lambda a, b: jnp.where(done, a, b), new, old)
    data = self.worlds.pick(done.reshape(1), fresh[0], data)  # Warp's contact pool: kept.
    geom_pos, ts, obs = pick(fresh[1:], (state.geom_pos, ts, obs))
    return State(data, geom_pos, ts, key, episodes, obs, reward, done, info)


def make_env(cfg: task.EnvConfig = task.EnvConfig(), impl: str = "jax",
             num_worlds: int | None = None) -> Env:
  """The functional environment for `cfg` (the paper's settings by default) on MJX's `impl`
  (`Env`)."""
  return Env(cfg, impl, num_worlds)
