"""MJX physics: every env's world in one batched MJX model, the whole tick in one jit.

Each env's stair is its own `geom_pos` rows (`randomize.stair_model`), so one compiled model
serves all stairs; a reset writes new rows and a fresh robot state for that env only.

Two implementations of MJX step the worlds (`IMPLS`):
  * `warp` (MJX-Warp, MuJoCo Warp's kernels behind JAX): moves the tracks' surfaces natively,
    solves only each world's active constraint rows. The default on a GPU. Its world-body
    geoms are static (their poses are computed once in `make_data`), so the stair boxes'
    poses are written into `data.geom_xpos` at every reset; its contacts are one pooled buffer
    for all worlds (fields in `DATA_NON_VMAP`), which a reset leaves alone.
  * `jax` (MJX's JAX implementation): ignores `surfacevel`, so it steps through
    `surfacevel.step`, a shim that adds the belts' velocity as C MuJoCo does. The default on a
    CPU, where it measured faster than Warp's CPU kernels (benchmarks/RESULTS.md).
"""

from __future__ import annotations

import os
import sys
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P
from mujoco import mjx

from mjx_flipper import agents, distributed, measure, randomize, surfacevel, task, train_tick, world
from terrains import shapes
from terrains import stairs as stairs_lib

IMPLS = ("jax", "warp")
# How MJX-Warp captures CUDA graphs of its kernels inside the jitted tick: Warp captures and
# replays one per buffer address set (`WARP`, MJX's default on a GPU), or captures with staging
# buffers copied inside / outside the graph (`WARP_STAGED` / `_EX`); measured in
# benchmarks/RESULTS.md. None: MJX's default (on the CPU, JAX's mode: the only one it runs).
GRAPH_MODES = ("WARP", "WARP_STAGED", "WARP_STAGED_EX")
# Contacts and constraint rows a world may hold under Warp (hard caps: rows past `NJMAX` are
# dropped). Random stairs make at most ~20 contacts (4 rows each) and 8 joint-limit rows.
NACON_PER_WORLD = 32
NJMAX = 160


def default_impl() -> str:
  """`warp` where JAX runs on a GPU, else `jax`."""
  return "warp" if jax.default_backend() in ("gpu", "cuda") else "jax"


def _warp_pooled(path) -> bool:
  """Whether a Data leaf (by tree path) is Warp's buffer shared by all worlds (no env axis)."""
  from mujoco.mjx._src.types import tree_path_to_attr_str
  from mujoco.mjx.warp import types as warp_types
  return tree_path_to_attr_str(path) in warp_types.DATA_NON_VMAP


class Carry(NamedTuple):
  train: train_tick.TrainState
  env: task.EnvState
  geom_pos: jax.Array  # (n, ngeom, 3) per-env geometry (stair boxes differ)
  data: mjx.Data  # batched (n, ...)


def step_tick(m: mjx.Model, d: mjx.Data, substeps: int, sensors_every_substep: bool = False,
              geom_surfacevel: jax.Array | None = None):
  """One world's control tick: `substeps` MJX steps. The agent reads the sensors after the
  last one only, so the others skip them (the rangefinders cast 12 rays at every geom).

  `geom_surfacevel` (ngeom, 6): the JAX impl's belt speeds (`surfacevel.step`); Warp reads
  them from the model.
  """
  quiet = m if sensors_every_substep else m.tree_replace(
      {"opt.disableflags": m.opt.disableflags | mjx.DisableBit.SENSOR})
  if geom_surfacevel is None:
    step = mjx.step
  else:
    step = lambda model, data: surfacevel.step(model, data, geom_surfacevel)
  d = jax.lax.fori_loop(0, substeps - 1, lambda _, x: step(quiet, x), d)
  return step(m, d)


# "1": build MuJoCo Warp's kernel modules in parallel up front (`preload_warp_kernels`); "0":
# on first use, one after another (Warp's own way).
PRELOAD_ENV, PRELOAD_DEFAULT = "MJX_FLIPPER_WARP_PRELOAD", "0"


def preload_warp_kernels() -> None:
  """Builds (or loads from the kernel cache) MuJoCo Warp's kernel modules on all host cores at
  once, before the first tick would build them one after another: most of a bare machine's
  cold start (benchmarks/RESULTS.md, issue 29). Kernels MuJoCo Warp makes per model are
  still built on first use."""
  import warp
  from mujoco.mjx import third_party
  try:
    warp.load_module(f"{third_party.__name__}.mujoco_warp", device="cuda", recursive=True,
                     max_workers=os.cpu_count() or 1)
  except Exception as e:  # noqa: BLE001  A speed-up only: first use builds them as ever.
    print(f"warning: preloading Warp kernels failed ({type(e).__name__}: {e}); they are "
          "built on first use", file=sys.stderr)


class MjxBackend:
  """Steps n worlds with MJX; `run` advances `n_ticks` control ticks in one jitted scan."""

  name = "mjx"

  def __init__(self, cfg: task.EnvConfig, num_envs: int, devices: int | None = None,
               impl: str | None = None, graph_mode: str | None = None, agent=None):
    """`agent`: an agent of `mjx_flipper.agents` (default `agents.make()`, the paper's).
    `devices`: how many of JAX's devices share the envs (default all; 1: no sharding).
    `impl`: `warp` or `jax` (default `default_impl()`). `graph_mode`: one of `GRAPH_MODES`
    (warp only)."""
    self.cfg, self.n = cfg, num_envs
    self.agent = agent if agent is not None else agents.make()
    self.impl = impl or default_impl()
    if self.impl not in IMPLS:
      raise ValueError(f"unknown physics impl {self.impl!r}; choose {' or '.join(IMPLS)}")
    if graph_mode not in (None, *GRAPH_MODES):
      raise ValueError(f"unknown warp graph mode {graph_mode!r}; choose "
                       f"{' or '.join(GRAPH_MODES)}")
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
    self.model = world.build_model(cfg.world)
    self.turns_boxes = randomize.turns_boxes(cfg.terrain)
    self.ids = world.Ids.of(self.model)
    self.model.geom_surfacevel[self.ids.track_geoms] = world.track_surfacevel(
        cfg.speed, 0.0, cfg.world.robot)
    local = jax.local_devices()[0]  # With several hosts, devices()[0] may be another's.
    if self.impl == "warp":
      import warp

      from mjx_flipper import cache
      cache.enable_warp_cache()  # Kernels built once per user and GPU, not once per run.
      warp.config.log_level = warp.LOG_WARNING  # Else a line per kernel module loaded.
      if local.platform == "gpu" and os.environ.get(PRELOAD_ENV, PRELOAD_DEFAULT) != "0":
        preload_warp_kernels()
      from mujoco.mjx.warp import types as warp_types
      self.mx = mjx.put_model(self.model, device=local, impl="warp", graph_mode=graph_mode
                              and getattr(warp_types.GraphMode, graph_mode))
      # Overflow warnings are a printf per world and step: slow on a GPU.
      self.mx = self.mx.tree_replace({"opt._impl.warn_overflow": 0})
      # Batched by vmap, as MJX-Warp wants: its contact buffer is pooled over the worlds.
      self.template = jax.jit(jax.vmap(lambda _: mjx.make_data(
          self.model, device=local, impl="warp", naconmax=NACON_PER_WORLD * num_envs,
          njmax=NJMAX)))(jnp.arange(num_envs))
      self.surfacevel = None
    else:
      self.mx = mjx.put_model(self.model, device=local)
      self.template = mjx.make_data(self.mx, device=local)  # One world; broadcast on use.
      self.surfacevel = jnp.asarray(self.model.geom_surfacevel, jnp.float32)
    self.rcfg = cfg.world.robot
    self._run = jax.jit(self._scan, static_argnums=1, donate_argnums=0)

  # -- state --------------------------------------------------------------------------------
  def _start_qpos(self, stair: task.Stairs):
    """qpos (n, nq) that sets each robot on its start landing (see `world.start_pose`)."""
    rc = self.rcfg
    start_h = task.start_height(stair)
    base = world.start_pose(stairs_lib.stairs(1, 0.0, 0.3), rc)  # Pose on flat ground.
    qpos = jnp.broadcast_to(jnp.asarray(self.model.qpos0, jnp.float32),
                            (stair.rise.shape[0], self.model.nq))
    qpos = qpos.at[:, :7].set(jnp.asarray(base, jnp.float32))
    return qpos.at[:, 2].add(start_h)

  def geom_pos(self, stair: task.Stairs):
    """Per-world geom positions (n, ngeom, 3): the model's, with each world's stair boxes."""
    boxes = randomize.box_centers(stair, self.cfg.world.n_boxes)
    pos = jnp.broadcast_to(self.mx.geom_pos, (stair.rise.shape[0],) + self.mx.geom_pos.shape)
    return pos.at[:, self.ids.box_geoms].set(boxes.astype(pos.dtype))

  def geom_quat(self, stair: task.Stairs):
    """Per-world geom orientations (n, ngeom, 4) where the terrain turns boxes (ramps,
    rubble; `randomize.turns_boxes`), else None: the model's own, unbatched."""
    if not self.turns_boxes:
      return None
    quats = randomize.box_poses(stair, self.cfg.world.n_boxes)[1]
    q = jnp.broadcast_to(self.mx.geom_quat, (stair.rise.shape[0],) + self.mx.geom_quat.shape)
    return q.at[:, self.ids.box_geoms].set(quats.astype(q.dtype))

  def fresh_data(self, stair):
    """Start states of the worlds on `stair` (n,): all of them, or one device's block."""
    if self.impl == "jax":
      n = stair.rise.shape[0]
      data = jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), self.template)
      return data.replace(qpos=self._start_qpos(stair))
    data = self.template.replace(qpos=self._start_qpos(stair))
    # World-body geoms are static under Warp: their poses are data, written here.
    boxes, quats = randomize.box_poses(stair, self.cfg.world.n_boxes)
    data = data.replace(geom_xpos=data.geom_xpos.at[:, self.ids.box_geoms].set(
        boxes.astype(data.geom_xpos.dtype)))
    if not self.turns_boxes:
      return data
    mats = randomize.quat_to_mat(quats).astype(data.geom_xmat.dtype)
    return data.replace(geom_xmat=data.geom_xmat.at[:, self.ids.box_geoms].set(
        mats.reshape(data.geom_xmat[:, self.ids.box_geoms].shape)))

  def _pick(self, reset, fresh: mjx.Data, data: mjx.Data) -> mjx.Data:
    """`fresh` where `reset` (n,), else `data`; Warp's pooled contact buffer stays as it is."""
    def pick(path, f, x):
      if self.impl == "warp" and _warp_pooled(path):
        return x
      return jnp.where(reset.reshape((-1,) + (1,) * (x.ndim - 1)), f, x)
    return jax.tree_util.tree_map_with_path(pick, fresh, data)

  def _check_kinds(self, stair: task.Stairs) -> None:
    """Refuses given terrains with turned boxes (ramps, rubble) in a backend built for a
    training terrain without any: its worlds do not batch orientations."""
    turned = np.isin(np.asarray(stair.kind), (shapes.RAMP, shapes.RUBBLE))
    if turned.any() and not self.turns_boxes:
      raise ValueError("ramps and rubble need a backend whose EnvConfig.terrain holds them "
                       "(randomize.turns_boxes)")

  def init(self, key, stair: task.Stairs | None = None) -> Carry:
    """A fresh carry; `stair` (n,) fixes the first stairs instead of sampling them."""
    if stair is not None:
      self._check_kinds(stair)
    k_train, k_stair = jax.random.split(key)
    train = train_tick.init_train_state(self.cfg, self.agent, k_train)
    if stair is None:
      stair = randomize.sample_stairs(self.cfg, k_stair, self.n, train.counters.episodes)
    data = self.fresh_data(stair)
    env = task.init_env_state(stair, data.qpos[:, :3])
    return self._typed(Carry(train, env, self.geom_pos(stair), data))

  # -- one tick -----------------------------------------------------------------------------
  def ctrl(self, env: task.EnvState):
    """Actuator controls (n, nu) from each env's flipper targets (front, rear pairs)."""
    return self._flipper_ctrl(*task.flipper_targets(env))

  def _flipper_ctrl(self, front_deg, rear_deg):
    """Actuator controls (n, nu) holding front / rear flipper angles (n,) deg."""
    ids = self.ids
    ctrl = jnp.zeros((front_deg.shape[0], self.model.nu), jnp.float32)
    ctrl = ctrl.at[:, ids.front_flipper_actuators].set(jnp.deg2rad(front_deg)[:, None])
    return ctrl.at[:, ids.rear_flipper_actuators].set(jnp.deg2rad(rear_deg)[:, None])

  def physics(self, geom_pos, data: mjx.Data, ctrl, geom_quat=None):
    """Steps every world `substeps` times with its own terrain (`geom_pos`, and `geom_quat`
    where it turns boxes); returns the batched data."""
    model, in_axes = randomize.stair_model(self.mx, geom_pos, geom_quat)

    def one_world(m, d, c):
      return step_tick(m, d.replace(ctrl=c), self.cfg.substeps, geom_surfacevel=self.surfacevel)

    return jax.vmap(one_world, in_axes=(in_axes, 0, 0))(model, data, ctrl)

  def _tick(self, carry: Carry, _):
    data = self.physics(carry.geom_pos, carry.data, self.ctrl(carry.env),
                        self.geom_quat(carry.env.stair) if self.impl == "jax" else None)
    finite = measure.healthy(data.qpos, data.qvel)
    meas = measure.from_sensordata(data.sensordata, self.ids)
    train, env, episodes, reset = train_tick.tick(self.cfg, self.agent, carry.train, carry.env,
                                                  meas, finite, self.shard)
    data = self._pick(reset, self.fresh_data(env.stair), data)
    geom_pos = jnp.where(reset[:, None, None], self.geom_pos(env.stair), carry.geom_pos)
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

  # -- fixed-pose rollouts (parity with C MuJoCo, baselines) ---------------------------------
  def rollout_fixed(self, stair: task.Stairs, front_deg, rear_deg, n_ticks: int):
    """Every world (n = self.n) on its stair with flippers held at (front, rear) deg (n,).

    Returns sensordata (n_ticks + 1, n, nsensordata): at the start and after each tick.
    """
    front = jnp.broadcast_to(jnp.asarray(front_deg, jnp.float32), (self.n,))
    rear = jnp.broadcast_to(jnp.asarray(rear_deg, jnp.float32), (self.n,))
    ctrl = self._flipper_ctrl(front, rear)
    self._check_kinds(stair)
    geom_pos = self.geom_pos(stair)
    geom_quat = self.geom_quat(stair) if self.impl == "jax" else None

    @jax.jit
    def run(data):
      model, in_axes = randomize.stair_model(self.mx, geom_pos, geom_quat)
      start = jax.vmap(mjx.forward, in_axes=(in_axes, 0))(model, data)  # Sensors, no motion.

      def tick(d, _):
        d = self.physics(geom_pos, d, ctrl, geom_quat)
        return d, d.sensordata

      _, trace = jax.lax.scan(tick, data, None, length=n_ticks)
      return jnp.concatenate([start.sensordata[None], trace])

    return run(self.fresh_data(stair))

  # -- checkpoint ---------------------------------------------------------------------------
  PHYSICS_FIELDS = ("qpos", "qvel", "act", "ctrl", "time", "qacc_warmstart")

  def physics_state(self, carry: Carry) -> dict:
    return {"geom_pos": carry.geom_pos,
            **{f: getattr(carry.data, f) for f in self.PHYSICS_FIELDS}}

  def restore(self, train, env, physics: dict) -> Carry:
    data = self.fresh_data(env.stair).replace(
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
