"""MJX physics: every env's world in one batched MJX model, the whole tick in one jit.

Each env's stair is its own `geom_pos` rows (`randomize`), so one compiled model serves all
stairs; a reset writes new rows and a fresh robot state for that env only.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec as P
from mujoco import mjx

from mjx_flipper import learner, measure, world
from terrains import stairs as stairs_lib


class Carry(NamedTuple):
  train: learner.TrainState
  env: learner.EnvState
  geom_pos: jax.Array  # (n, ngeom, 3) per-env geometry (stair boxes differ)
  data: mjx.Data  # batched (n, ...)


def randomize(mx: mjx.Model, geom_pos):
  """The batched model for per-env `geom_pos` (n, ngeom, 3) and its vmap `in_axes`."""
  in_axes = jax.tree.map(lambda _: None, mx)
  in_axes = in_axes.tree_replace({"geom_pos": 0})
  return mx.tree_replace({"geom_pos": geom_pos}), in_axes


def step_tick(m: mjx.Model, d: mjx.Data, substeps: int, sensors_every_substep: bool = False):
  """One world's control tick: `substeps` MJX steps. The learner reads the sensors after the
  last one only, so the others skip them (the rangefinders cast 12 rays at every geom)."""
  quiet = m if sensors_every_substep else m.tree_replace(
      {"opt.disableflags": m.opt.disableflags | mjx.DisableBit.SENSOR})
  d = jax.lax.fori_loop(0, substeps - 1, lambda _, x: mjx.step(quiet, x), d)
  return mjx.step(m, d)


class MjxBackend:
  """Steps n worlds with MJX; `run` advances `n_ticks` control ticks in one jitted scan."""

  name = "mjx"

  def __init__(self, cfg: learner.EnvConfig, num_envs: int, devices: int | None = None):
    """`devices`: how many of JAX's devices share the envs (default all; 1: no sharding)."""
    self.cfg, self.n = cfg, num_envs
    devs = jax.devices()[:devices] if devices else jax.devices()
    if devices and len(devs) < devices:
      raise ValueError(f"--devices {devices}: JAX sees only {len(devs)} devices")
    if num_envs % len(devs):
      raise ValueError(f"--num-envs {num_envs} must be a multiple of the {len(devs)} devices")
    self.mesh = jax.sharding.Mesh(np.array(devs), ("envs",)) if len(devs) > 1 else None
    self.shard = learner.Shard("envs" if self.mesh else None)
    self.model = world.build_model(cfg.world)
    self.ids = world.Ids.of(self.model)
    local = jax.local_devices()[0]  # With several hosts, devices()[0] may be another's.
    self.mx = mjx.put_model(self.model, device=local)
    self.template = mjx.make_data(self.mx, device=local)
    self.rcfg = cfg.world.robot
    self._run = jax.jit(self._scan, static_argnums=1, donate_argnums=0)

  # -- state --------------------------------------------------------------------------------
  def _start_qpos(self, stair: learner.Stairs):
    """qpos (n, nq) that sets each robot on its start landing (see `world.start_pose`)."""
    rc = self.rcfg
    start_h = jnp.where(stair.direction == learner.DESCEND, stair.n_steps * stair.rise, 0.0)
    base = world.start_pose(stairs_lib.stairs(1, 0.0, 0.3), rc)  # Pose on flat ground.
    qpos = jnp.broadcast_to(self.template.qpos, (stair.rise.shape[0], self.model.nq))
    qpos = qpos.at[:, :7].set(jnp.asarray(base, jnp.float32))
    return qpos.at[:, 2].add(start_h)

  def _geom_pos(self, stair: learner.Stairs):
    boxes = learner.box_centers(stair, self.cfg.world.n_boxes)
    pos = jnp.broadcast_to(self.mx.geom_pos, (stair.rise.shape[0],) + self.mx.geom_pos.shape)
    return pos.at[:, self.ids.box_geoms].set(boxes.astype(pos.dtype))

  def _fresh_data(self, stair):
    n = stair.rise.shape[0]
    data = jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), self.template)
    return data.replace(qpos=self._start_qpos(stair))

  def init(self, key, stair: learner.Stairs | None = None) -> Carry:
    """A fresh carry; `stair` (n,) fixes the first stairs instead of sampling them."""
    k_train, k_stair = jax.random.split(key)
    train = learner.init_train_state(self.cfg, k_train)
    if stair is None:
      stair = learner.sample_stairs(self.cfg, k_stair, self.n, train.episodes)
    data = self._fresh_data(stair)
    env = learner.init_env_state(stair, data.qpos[:, :3])
    return self._typed(Carry(train, env, self._geom_pos(stair), data))

  # -- one tick -----------------------------------------------------------------------------
  def _ctrl(self, env: learner.EnvState):
    ids = self.ids
    front, rear = learner.flipper_targets(env)
    ctrl = jnp.zeros((env.action.shape[0], self.model.nu), jnp.float32)
    drive = jnp.asarray(world.drive_ctrl(ids, self.cfg.speed, 0.0, self.rcfg), jnp.float32)
    ctrl = ctrl.at[:, ids.drive_actuators].set(drive)
    ctrl = ctrl.at[:, ids.front_flipper_actuators].set(jnp.deg2rad(front)[:, None])
    return ctrl.at[:, ids.rear_flipper_actuators].set(jnp.deg2rad(rear)[:, None])

  def physics(self, geom_pos, data: mjx.Data, ctrl):
    """Steps every world `substeps` times with its own stair; returns the batched data."""
    model, in_axes = randomize(self.mx, geom_pos)

    def one_world(m, d, c):
      return step_tick(m, d.replace(ctrl=c), self.cfg.substeps)

    return jax.vmap(one_world, in_axes=(in_axes, 0, 0))(model, data, ctrl)

  def _tick(self, carry: Carry, _):
    data = self.physics(carry.geom_pos, carry.data, self._ctrl(carry.env))
    finite = (jnp.all(jnp.isfinite(data.qpos), -1) & jnp.all(jnp.abs(data.qvel) < 1e3, -1)
              & (data.qpos[:, 2] > -2.0))
    meas = measure.from_sensordata(data.sensordata, self.ids)
    train, env, episodes, reset = learner.tick(self.cfg, carry.train, carry.env, meas, finite,
                                               self.shard)
    fresh = self._fresh_data(env.stair)
    pick = lambda f, x: jnp.where(reset.reshape((-1,) + (1,) * (x.ndim - 1)), f, x)
    data = jax.tree.map(pick, fresh, data)
    geom_pos = pick(self._geom_pos(env.stair), carry.geom_pos)
    return Carry(train, env, geom_pos, data), episodes

  def _scan(self, carry: Carry, n_ticks: int):
    scan = lambda c: jax.lax.scan(self._tick, c, None, length=n_ticks)
    if self.mesh is None:
      return scan(carry)
    # Each device steps its block of envs; the learner all-gathers the Q-update lists.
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
    carry, episodes = self._run(carry, n_ticks)
    if self.mesh is not None:
      # XLA returns zero-size leaves (e.g. `act` of a model without activations) replicated;
      # put them back on the env axis, or the next call would compile again.
      carry = jax.device_put(carry, self._shardings(carry))
    return carry, episodes

  def compile(self, carry: Carry, n_ticks: int) -> None:
    """Compiles `run` for this carry without running it (fills the persistent cache)."""
    self._run.lower(carry, n_ticks).compile()

  def _shardings(self, carry: Carry):
    return jax.tree.map(lambda spec: NamedSharding(self.mesh, spec), self._specs(carry),
                        is_leaf=lambda x: isinstance(x, P))

  # -- checkpoint ---------------------------------------------------------------------------
  PHYSICS_FIELDS = ("qpos", "qvel", "act", "ctrl", "time", "qacc_warmstart")

  def physics_state(self, carry: Carry) -> dict:
    return {"geom_pos": carry.geom_pos,
            **{f: getattr(carry.data, f) for f in self.PHYSICS_FIELDS}}

  def restore(self, train, env, physics: dict) -> Carry:
    data = self._fresh_data(env.stair).replace(
        **{f: jnp.asarray(physics[f]) for f in self.PHYSICS_FIELDS if f in physics})
    return self._typed(Carry(train, env, jnp.asarray(physics["geom_pos"]), data))

  def _typed(self, carry: Carry) -> Carry:
    """Gives the carry the scan's output types and placement (committed to the device; an
    uncommitted first carry made the second call recompile) and its own buffers (the scan
    donates its carry; shared or broadcast leaves cannot be donated)."""
    out = jax.eval_shape(lambda c: self._scan(c, 1), carry)[0]
    copy = jax.tree.map(lambda x, o: jnp.array(x, dtype=o.dtype, copy=True), carry, out)
    if self.mesh is None:
      return jax.device_put(copy, jax.devices()[0])
    # Host values: every process computed the same carry, each places its own shards.
    return jax.device_put(jax.tree.map(np.asarray, copy), self._shardings(copy))
