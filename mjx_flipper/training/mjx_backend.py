"""MJX training backend: every env's world in one batched MJX model (`mjx_worlds`), the
whole training tick (physics, task, agent, resets) in one jitted scan, sharded over devices.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P
from mujoco import mjx

from mjx_flipper import agents
from mjx_flipper.core import distributed, measure, randomize, task
from mjx_flipper.physics import mjx_worlds
from mjx_flipper.training import train_tick


class Carry(NamedTuple):
  train: train_tick.TrainState
  env: task.EnvState
  geom_pos: jax.Array  # (n, ngeom, 3) per-env geometry (stair boxes differ)
  data: mjx.Data  # batched (n, ...)


class MjxBackend:
  """Steps n worlds with MJX; `run` advances `n_ticks` control ticks in one jitted scan."""

  name = "mjx"

  def __init__(self, cfg: task.EnvConfig, num_envs: int, devices: int | None = None,
               impl: str | None = None, graph_mode: str | None = None, agent=None):
    """`agent`: an agent of `mjx_flipper.agents` (default `agents.make()`, the paper's).
    `devices`: how many of JAX's devices share the envs (default all; 1: no sharding).
    `impl`: `warp` or `jax` (default `mjx_worlds.default_impl()`). `graph_mode`: one of
    `mjx_worlds.GRAPH_MODES` (warp only)."""
    self.cfg, self.n = cfg, num_envs
    self.agent = agent if agent is not None else agents.make()
    self.impl = impl or mjx_worlds.default_impl()  # Checked by `mjx_worlds.Worlds`, with graph_mode.
    if devices is None and not hasattr(self.agent, "table"):
      devices = 1  # A per-env rollout (PPO) is not split over devices.
    devs = jax.devices()[:devices] if devices else jax.devices()
    if devices and len(devs) < devices:
      raise ValueError(f"--devices {devices}: JAX sees only {len(devs)} devices")
    if num_envs % len(devs):
      raise ValueError(f"--num-envs {num_envs} must be a multiple of the {len(devs)} devices")
    if self.impl == "warp" and len(devs) > 1:
      # Warp's contacts are one buffer per device, not per env: not yet split by shard_map.
      raise ValueError("--physics-impl warp runs on one device; pass --devices 1 or "
                       "--physics-impl jax to shard")
    self.mesh = jax.sharding.Mesh(np.array(devs), ("envs",)) if len(devs) > 1 else None
    self.shard = distributed.Shard("envs" if self.mesh else None)
    self.worlds = mjx_worlds.Worlds(cfg, num_envs, self.impl, graph_mode)
    self.ids = self.worlds.ids
    self._run = jax.jit(self._scan, static_argnums=1, donate_argnums=0)
    # A fresh carry as one program: run op by op it was 228 small compiles (5 s of a bare
    # start on 2 CPU cores), each a miss of the persistent cache's 1 s threshold.
    self._fresh = jax.jit(self._fresh_carry)
    self._restored = jax.jit(self._restored_carry)

  def init(self, key, stair: task.Stairs | None = None) -> Carry:
    """A fresh carry; `stair` (n,) fixes the first stairs instead of sampling them."""
    if stair is not None:
      self.worlds.check_kinds(stair)
    return self._placed(self._fresh(key, stair))

  def _fresh_carry(self, key, stair: task.Stairs | None) -> Carry:
    k_train, k_stair = jax.random.split(key)
    train = train_tick.init_train_state(self.cfg, self.agent, k_train, self.n)
    if stair is None:
      stair = randomize.sample_stairs(self.cfg, k_stair, self.n, train.counters.episodes)
    data = self.worlds.fresh_data(stair)
    env = task.init_env_state(stair, data.qpos[:, :3])
    return _own_buffers(Carry(train, env, self.worlds.geom_pos(stair), data))

  # -- one tick -----------------------------------------------------------------------------
  def _tick(self, carry: Carry, _):
    w = self.worlds
    data = w.step(carry.geom_pos, carry.data, w.ctrl(carry.env), w.step_shape(carry.env.stair))
    finite = measure.healthy(data.qpos, data.qvel)
    meas = measure.from_sensordata(data.sensordata, self.ids)
    train, env, episodes, reset = train_tick.tick(self.cfg, self.agent, carry.train, carry.env,
                                                  meas, finite, self.shard)
    data = w.pick(reset, w.fresh_data(env.stair), data)
    geom_pos = jnp.where(reset[:, None, None], w.geom_pos(env.stair), carry.geom_pos)
    return Carry(train, env, geom_pos, data), episodes

  def _scan(self, carry: Carry, n_ticks: int):
    scan = lambda c: jax.lax.scan(self._tick, c, None, length=n_ticks)
    if self.mesh is None:
      return scan(carry)
    # Each device steps its block of envs; the agent all-gathers its update lists.
    return jax.shard_map(scan, mesh=self.mesh, in_specs=(self._specs(carry),),
                         out_specs=(self._specs(carry), P(None, "envs")), check_vma=False)(carry)

  @staticmethod
  def _specs(carry: Carry) -> Carry:
    """Replicated train state; everything else split along its leading env axis."""
    per_env = lambda tree: jax.tree.map(lambda _: P("envs"), tree)
    return Carry(jax.tree.map(lambda _: P(), carry.train), per_env(carry.env), P("envs"),
                 per_env(carry.data))

  def run(self, carry: Carry, n_ticks: int):
    """Advances `n_ticks` ticks; returns the carry and the stacked `Episodes` (n_ticks, n)."""
    carry, episodes = self._run(self._in_scan_types(carry, n_ticks), n_ticks)
    if self.mesh is not None:
      # XLA returns zero-size leaves (e.g. `act` of a model without activations) replicated;
      # put them back on the env axis, or the next call would compile again.
      carry = jax.device_put(carry, self._shardings(carry))
    return carry, episodes

  def compile(self, carry: Carry, n_ticks: int) -> None:
    """Compiles `run` for this carry without running it (fills the persistent cache)."""
    self._run.lower(self._in_scan_types(carry, n_ticks), n_ticks).compile()

  def _shardings(self, carry: Carry):
    return jax.tree.map(lambda spec: NamedSharding(self.mesh, spec), self._specs(carry),
                        is_leaf=lambda x: isinstance(x, P))

  # -- checkpoint ---------------------------------------------------------------------------
  PHYSICS_FIELDS = ("qpos", "qvel", "act", "ctrl", "time", "qacc_warmstart")

  def physics_state(self, carry: Carry) -> dict:
    return {"geom_pos": carry.geom_pos,
            **{f: getattr(carry.data, f) for f in self.PHYSICS_FIELDS}}

  def restore(self, train, env, physics: dict) -> Carry:
    physics = {f: physics[f] for f in ("geom_pos", *self.PHYSICS_FIELDS) if f in physics}
    return self._placed(self._restored(train, env, physics))

  def _restored_carry(self, train, env, physics: dict) -> Carry:
    data = self.worlds.fresh_data(env.stair).replace(
        **{f: physics[f] for f in self.PHYSICS_FIELDS if f in physics})
    return _own_buffers(Carry(train, env, physics["geom_pos"], data))

  def _in_scan_types(self, carry: Carry, n_ticks: int) -> Carry:
    """`carry` in the types the scan returns it in. A fresh carry may hold a leaf the scan
    returns in another type (a plug-in agent's weakly typed state that a tick makes strongly
    typed): run as it is, the second call would see other types and compile the whole program
    again. The trace made here is the one `_run` then uses (JAX caches it): the common case
    costs no second trace, and a chunk 3 ms on dev."""
    out = self._run.trace(carry, n_ticks).out_info[0]
    same = jax.tree.map(lambda x, o: (x.shape, x.dtype, getattr(x, "weak_type", False))
                        == (o.shape, o.dtype, o.weak_type), carry, out)
    if all(jax.tree.leaves(same)):
      return carry
    typed = jax.tree.map(lambda x, o: jnp.asarray(x, dtype=o.dtype), carry, out)
    return typed if self.mesh is None else jax.device_put(typed, self._shardings(typed))

  def _placed(self, carry: Carry) -> Carry:
    """Commits the carry to the device (an uncommitted first carry made the second call
    recompile) or, sharded, places each process's shards."""
    if self.mesh is None:
      return jax.device_put(carry, jax.devices()[0])
    # Host values: every process computed the same carry, each places its own shards.
    return jax.device_put(jax.tree.map(np.asarray, carry), self._shardings(carry))


def _own_buffers(carry: Carry) -> Carry:
  """`carry` with every leaf in a buffer of its own: the scan donates its carry, and a leaf
  shared with another or broadcast (or passed through from the caller) cannot be donated."""
  return jax.tree.map(lambda x: jnp.array(x, copy=True), carry)
