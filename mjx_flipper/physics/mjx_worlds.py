"""n MJX worlds of the crawler, each on its own terrain: the per-world functions that the
trainer's backend (`mjx_backend`), the functional env (`envs`), the benchmarks and the tests
share. Nothing here learns or keeps episodes.

  worlds = mjx_worlds.Worlds(cfg, n)                   # impl "warp" on a GPU, "jax" on a CPU
  geom_pos, data = worlds.geom_pos(stair), worlds.fresh_data(stair)   # stair: task.Stairs (n,)
  data = worlds.step(geom_pos, data, worlds.flipper_ctrl(front_deg, rear_deg),
                     worlds.step_shape(stair))                        # one tick

Each world's terrain is its own `geom_pos` rows (`randomize.stair_model`; and `geom_quat`
where the terrain turns boxes, `geom_size` where it sizes them: `step_shape`), so one
compiled model serves every terrain.

Two implementations of MJX step the worlds (`IMPLS`):
  * `warp` (MJX-Warp, MuJoCo Warp's kernels behind JAX): moves the tracks' surfaces natively,
    solves only each world's active constraint rows. The default on a GPU. Its world-body
    geoms are static (their poses are computed once in `make_data`), so the terrain boxes'
    poses are written into `data.geom_xpos` / `geom_xmat` by `fresh_data`; its contacts are
    one pooled buffer for all worlds (fields in `DATA_NON_VMAP`), which `pick` leaves alone.
  * `jax` (MJX's JAX implementation): ignores `surfacevel`, so it steps through
    `surfacevel.step`, a shim that adds the belts' velocity as C MuJoCo does. The default on a
    CPU, where it measured faster than Warp's CPU kernels (benchmarks/RESULTS.md).
"""

from __future__ import annotations

import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from mjx_flipper.core import randomize, task, world
from mjx_flipper.physics import surfacevel
from terrains import shapes
from terrains import stairs as stairs_lib

IMPLS = ("jax", "warp")
# How MJX-Warp captures CUDA graphs of its kernels inside the jitted tick: Warp captures and
# replays one per buffer address set (`WARP`, MJX's default on a GPU), or captures with staging
# buffers copied inside / outside the graph (`WARP_STAGED` / `_EX`); measured in
# benchmarks/RESULTS.md. None: MJX's default (on the CPU, JAX's mode: the only one it runs).
GRAPH_MODES = ("WARP", "WARP_STAGED", "WARP_STAGED_EX")
# Contacts and constraint rows a world may hold under Warp (hard caps: contacts past the pool
# and rows past `NJMAX` are dropped). Measured on physics v4 over 168 episodes of every family
# at 6 poses (benchmarks/contact_budget.py --robot v4): at most 28 contacts and 112 rows in a
# world (4 rows per contact of the pyramidal cone, standing on -40/-40), 5.0 on average; the
# caps keep v3's 1.7x headroom over the worst world.
NACON_PER_WORLD = 48
NJMAX = 192
# "1" (on a GPU, the default): build the MuJoCo Warp modules a tick needs on all host cores
# up front (`preload_warp_kernels`); "0": on first use, one after another (Warp's own way).
# On dev's 2 CPU cores, from an empty cache, the first step came 19-32 % sooner (the same 38
# modules built, in parallel); preloading every module (59) was no faster than not at all
# (benchmarks/RESULTS.md, "Warp preload"). On a GPU host it is unmeasured.
PRELOAD_ENV, PRELOAD_DEFAULT = "MJX_FLIPPER_WARP_PRELOAD", "1"


def default_impl() -> str:
  """`warp` where JAX runs on a GPU, else `jax`."""
  return "warp" if jax.default_backend() in ("gpu", "cuda") else "jax"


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


# The MuJoCo Warp modules a training tick of this robot builds (the lazy build's log on dev,
# benchmarks/RESULTS.md): its sphere / capsule vs box / plane pairs use primitive
# colliders only, so the convex, SDF, flex, BVH and render modules are never needed.
STEP_MODULES = tuple(f"mujoco.mjx.third_party.mujoco_warp._src.{m}" for m in (
    "smooth", "passive", "sensor", "derivative", "forward", "solver", "support",
    "constraint")) + ("mujoco.mjx.warp.ffi",)


def preload_warp_kernels(device: str = "cuda", modules=STEP_MODULES) -> None:
  """Builds (or loads from the kernel cache) the MuJoCo Warp modules a tick needs on all host
  cores at once, before the first tick would build them one after another: most of a bare
  machine's cold start (benchmarks/RESULTS.md, the GPU cold start). `modules`: names (default
  `STEP_MODULES`), or None for every module of MuJoCo Warp. Kernels MuJoCo Warp makes per
  model are still built on first use."""
  import warp
  from mujoco.mjx import third_party  # noqa: F401  Imports the modules to load.
  from mujoco.mjx import warp as _
  cores = os.cpu_count() or 1
  try:
    if modules is None:
      warp.load_module(f"{third_party.__name__}.mujoco_warp", device=device, recursive=True,
                       max_workers=cores)
    else:
      warp.force_load(device=device, modules=[warp.get_module(m) for m in modules],
                      max_workers=cores)
  except Exception as e:  # noqa: BLE001  A speed-up only: first use builds them as ever.
    print(f"warning: preloading Warp kernels failed ({type(e).__name__}: {e}); they are "
          "built on first use", file=sys.stderr)


def _warp_pooled(path) -> bool:
  """Whether a Data leaf (by tree path) is Warp's buffer shared by all worlds (no env axis)."""
  from mujoco.mjx._src.types import tree_path_to_attr_str
  from mujoco.mjx.warp import types as warp_types
  return tree_path_to_attr_str(path) in warp_types.DATA_NON_VMAP


class Worlds:
  """`n` worlds of `cfg`'s robot and terrain on one device, stepped by MJX (`impl`)."""

  def __init__(self, cfg: task.EnvConfig, n: int, impl: str | None = None,
               graph_mode: str | None = None, pooled_worlds: int | None = None,
               nacon_per_world: int = NACON_PER_WORLD, njmax: int = NJMAX):
    """`impl`: one of `IMPLS` (default `default_impl()`); `graph_mode`: one of `GRAPH_MODES`
    (warp only; None: MJX's default). `pooled_worlds` (warp): how many worlds share the
    contact buffer (default n; a functional env of one world that its user vmaps over N
    worlds passes N). `nacon_per_world`, `njmax` (warp): the buffers' caps (default the
    measured ones above; other values for benchmarks/profile_step.py)."""
    self.cfg, self.n, self.graph_mode = cfg, n, graph_mode
    self.impl = impl or default_impl()
    if self.impl not in IMPLS:
      raise ValueError(f"unknown physics impl {self.impl!r}; choose {' or '.join(IMPLS)}")
    if graph_mode not in (None, *GRAPH_MODES):
      raise ValueError(f"unknown warp graph mode {graph_mode!r}; choose "
                       f"{' or '.join(GRAPH_MODES)}")
    self.model = world.build_model(cfg.world)
    self.turns_boxes = randomize.turns_boxes(cfg.terrain)
    self.sizes_boxes = randomize.sizes_boxes(cfg.terrain)
    self.ids = world.Ids.of(self.model)
    self.model.geom_surfacevel[self.ids.track_geoms] = world.track_surfacevel(
        cfg.speed, 0.0, cfg.world.robot)
    local = jax.local_devices()[0]  # With several hosts, devices()[0] may be another's.
    if self.impl == "warp":  # Before Warp initialises: its kernel cache dir.
      import warp

      from mjx_flipper.io import cache
      cache.enable_warp_cache()  # Kernels built once per user and GPU, not once per run.
      warp.config.log_level = warp.LOG_WARNING  # Else a line per kernel module loaded.
      if local.platform == "gpu" and os.environ.get(PRELOAD_ENV, PRELOAD_DEFAULT) != "0":
        preload_warp_kernels()
    self.mx = self.put(self.model)
    if self.impl == "warp":
      # Batched by vmap, as MJX-Warp wants: its contact buffer is pooled over the worlds.
      self.template = jax.jit(jax.vmap(lambda _: mjx.make_data(
          self.model, device=local, impl="warp", naconmax=nacon_per_world * (pooled_worlds or n),
          njmax=njmax)))(jnp.arange(n))
      self.surfacevel = None
    else:
      self._jax_template = (None, None)  # (mx, its one-world data): made on first use.
      self.surfacevel = jnp.asarray(self.model.geom_surfacevel, jnp.float32)

  def put(self, model) -> mjx.Model:
    """`model` (a C MjModel of this robot and terrain, e.g. with other solver options) as
    these worlds' MJX model on their device and impl (assign it to `mx` to step with it;
    MJX-JAX's `fresh_data` then makes data of its shapes)."""
    local = jax.local_devices()[0]
    if self.impl == "jax":
      return mjx.put_model(model, device=local)
    from mujoco.mjx.warp import types as warp_types
    mx = mjx.put_model(model, device=local, impl="warp", graph_mode=self.graph_mode
                       and getattr(warp_types.GraphMode, self.graph_mode))
    # Overflow warnings are a printf per world and step: slow on a GPU.
    return mx.tree_replace({"opt._impl.warn_overflow": 0})

  # -- terrain and start state (stair: task.Stairs with a leading axis of n) ----------------
  def start_qpos(self, stair: task.Stairs):
    """qpos (n, nq) that sets each robot on its start landing (see `world.start_pose`)."""
    start_h = self.terrain(stair).start_height
    base = world.start_pose(stairs_lib.stairs(1, 0.0, 0.3), self.cfg.world.robot)  # Flat.
    qpos = jnp.broadcast_to(jnp.asarray(self.model.qpos0, jnp.float32),
                            (stair.rise.shape[0], self.model.nq))
    qpos = qpos.at[:, :7].set(jnp.asarray(base, jnp.float32))
    return qpos.at[:, 2].add(start_h)

  def terrain(self, stair: task.Stairs):
    """Each world's `terrains.shapes.Terrain` (boxes (n, n_boxes, ...), start, goal edge)."""
    return randomize.terrain_of(stair, self.cfg.world.n_boxes)

  def geom_pos(self, stair: task.Stairs):
    """Per-world geom positions (n, ngeom, 3): the model's, with each world's terrain boxes."""
    return randomize.with_boxes(self.mx.geom_pos, self.ids.box_geoms,
                                self.terrain(stair).box_pos)

  def geom_quat(self, stair: task.Stairs):
    """Per-world geom orientations (n, ngeom, 4) where the terrain turns boxes (ramps,
    rubble; `randomize.turns_boxes`), else None: the model's own, unbatched. Warp reads them
    from `fresh_data`'s `geom_xmat` instead: pass None to its `step`."""
    if not self.turns_boxes:
      return None
    return randomize.with_boxes(self.mx.geom_quat, self.ids.box_geoms,
                                self.terrain(stair).box_quat)

  def step_shape(self, stair: task.Stairs) -> dict:
    """The per-world model fields besides `geom_pos` that `step` batches for worlds on
    `stair`: `geom_quat` where the terrain turns boxes (MJX-JAX only: Warp reads orientations
    from `fresh_data`'s `geom_xmat`), `geom_size` and its bounds where it sizes them (both
    impls: collisions and rays read sizes from the model)."""
    shape, terrain = {}, self.terrain(stair)
    if self.impl == "jax" and self.turns_boxes:
      shape["geom_quat"] = randomize.with_boxes(self.mx.geom_quat, self.ids.box_geoms,
                                                terrain.box_quat)
    if self.sizes_boxes:
      shape.update(randomize.size_fields(self.mx, self.ids.box_geoms, terrain.box_size))
    return shape

  def fresh_data(self, stair: task.Stairs) -> mjx.Data:
    """Start states (batched, n) of the worlds on `stair`: all of them, or one device's
    block."""
    if self.impl == "jax":
      n = stair.rise.shape[0]
      mx, template = self._jax_template
      if mx is not self.mx:  # MJX-JAX's data is shaped by its model (constraint rows).
        with jax.ensure_compile_time_eval():  # Concrete even when fresh_data is traced.
          template = mjx.make_data(self.mx, device=jax.local_devices()[0])
        self._jax_template = (self.mx, template)
      data = jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), template)
      return data.replace(qpos=self.start_qpos(stair))
    data = self.template.replace(qpos=self.start_qpos(stair))
    box_pos, box_mat = self.box_poses(stair)
    data = data.replace(geom_xpos=data.geom_xpos.at[:, self.ids.box_geoms].set(
        box_pos.astype(data.geom_xpos.dtype)))
    if box_mat is None:
      return data
    at_boxes = data.geom_xmat[:, self.ids.box_geoms]
    return data.replace(geom_xmat=data.geom_xmat.at[:, self.ids.box_geoms].set(
        box_mat.reshape(at_boxes.shape).astype(at_boxes.dtype)))

  def box_poses(self, stair: task.Stairs):
    """Each world's terrain boxes as MuJoCo Warp wants them: positions (n, n_boxes, 3) and,
    where the terrain turns boxes, rotation matrices (n, n_boxes, 3, 3), else None. World-body
    geoms are static under Warp: their poses are data (`geom_xpos` / `geom_xmat`), not the
    model's, and are written once per episode (`fresh_data`)."""
    terrain = self.terrain(stair)
    if not self.turns_boxes:
      return terrain.box_pos, None
    mats = randomize.quat_to_mat(terrain.box_quat)
    return terrain.box_pos, mats.reshape(terrain.box_quat.shape[:-1] + (3, 3))

  def pick(self, reset, fresh: mjx.Data, data: mjx.Data) -> mjx.Data:
    """`fresh` where `reset` (n,), else `data`; Warp's pooled contact buffer stays as it is."""
    def pick(path, f, x):
      if self.impl == "warp" and _warp_pooled(path):
        return x
      return jnp.where(reset.reshape((-1,) + (1,) * (x.ndim - 1)), f, x)
    return jax.tree_util.tree_map_with_path(pick, fresh, data)

  def check_kinds(self, stair: task.Stairs) -> None:
    """Refuses given terrains with turned boxes (ramps, rubble, blocks) or sized ones
    (blocks) in worlds built for a training terrain without any: they do not batch
    orientations or sizes."""
    kinds = {shapes.KINDS[k] for k in np.unique(np.asarray(stair.kind))}
    if kinds & set(shapes.TURNED_KINDS) and not self.turns_boxes:
      raise ValueError("ramps, rubble and blocks need a backend whose EnvConfig.terrain "
                       "holds them (randomize.turns_boxes)")
    if kinds & set(shapes.SIZED_KINDS) and not self.sizes_boxes:
      raise ValueError("blocks need a backend whose EnvConfig.terrain holds them "
                       "(randomize.sizes_boxes)")

  # -- controls and one control tick ----------------------------------------------------------
  def flipper_ctrl(self, front_deg, rear_deg):
    """Actuator controls (n, nu) holding front / rear flipper angles (n,) deg."""
    ids = self.ids
    ctrl = jnp.zeros((front_deg.shape[0], self.model.nu), jnp.float32)
    ctrl = ctrl.at[:, ids.front_flipper_actuators].set(jnp.deg2rad(front_deg)[:, None])
    return ctrl.at[:, ids.rear_flipper_actuators].set(jnp.deg2rad(rear_deg)[:, None])

  def ctrl(self, env: task.EnvState):
    """Actuator controls (n, nu) from each env's flipper targets (front, rear pairs)."""
    return self.flipper_ctrl(*task.flipper_targets(env))

  def step(self, geom_pos, data: mjx.Data, ctrl, shape: dict | None = None,
           sensors_every_substep: bool = False) -> mjx.Data:
    """One control tick: every world `substeps` MJX steps on its own terrain (`geom_pos` (n,
    ngeom, 3), and the fields of `step_shape` where it turns or sizes boxes) under `ctrl`
    (n, nu)."""
    model, in_axes = randomize.stair_model(self.mx, geom_pos, shape)

    def one_world(m, d, c):
      return step_tick(m, d.replace(ctrl=c), self.cfg.substeps, sensors_every_substep,
                       self.surfacevel)

    return jax.vmap(one_world, in_axes=(in_axes, 0, 0))(model, data, ctrl)

  def forward(self, geom_pos, data: mjx.Data, shape: dict | None = None) -> mjx.Data:
    """Every world's sensors and derived quantities at its state, with no motion."""
    model, in_axes = randomize.stair_model(self.mx, geom_pos, shape)
    return jax.vmap(mjx.forward, in_axes=(in_axes, 0))(model, data)

  # -- fixed-pose rollouts (parity with C MuJoCo, baselines) ---------------------------------
  def rollout_fixed(self, stair: task.Stairs, front_deg, rear_deg, n_ticks: int):
    """Every world (n) on its stair with flippers held at (front, rear) deg (n,).

    Returns sensordata (n_ticks + 1, n, nsensordata): at the start and after each tick.
    """
    front = jnp.broadcast_to(jnp.asarray(front_deg, jnp.float32), (self.n,))
    rear = jnp.broadcast_to(jnp.asarray(rear_deg, jnp.float32), (self.n,))
    ctrl = self.flipper_ctrl(front, rear)
    self.check_kinds(stair)
    geom_pos, shape = self.geom_pos(stair), self.step_shape(stair)

    @jax.jit
    def run(data):
      start = self.forward(geom_pos, data, shape)

      def tick(d, _):
        d = self.step(geom_pos, d, ctrl, shape)
        return d, d.sensordata

      _, trace = jax.lax.scan(tick, data, None, length=n_ticks)
      return jnp.concatenate([start.sensordata[None], trace])

    return run(self.fresh_data(stair))
