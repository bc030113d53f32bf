"""C MuJoCo physics on all CPU cores, behind the same training tick as the MJX backend.

Each env has its own compiled model (its stair built in, see `world.compile_with_stair`) and
MjData. A tick steps every env `substeps` times on a thread pool: `mujoco.mj_step` releases
the GIL, so the threads run in parallel. Observation, reward, termination, schedule and the
Q-update are `train_tick.tick`, jitted once, exactly as on MJX.
"""

from __future__ import annotations

import concurrent.futures
import os
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_flipper import agents
from mjx_flipper.core import measure, randomize, task, world
from mjx_flipper.physics import sim
from mjx_flipper.training import train_tick
from terrains import shapes
from terrains import stairs as stairs_lib


class Carry(NamedTuple):
  train: train_tick.TrainState
  env: task.EnvState


def _stair(stair: task.Stairs, i: int, n_boxes: int) -> stairs_lib.Stair:
  direction = "climb" if int(stair.direction[i]) == task.CLIMB else "descend"
  return stairs_lib.terrain(shapes.KINDS[int(stair.kind[i])], int(stair.n_steps[i]),
                            float(stair.rise[i]), float(stair.tread[i]), direction,
                            seed=int(stair.seed[i]), n_boxes=n_boxes)


class CpuBackend:
  """Steps n worlds with C MuJoCo on `threads` threads (default: all cores)."""

  name = "cpu"

  def __init__(self, cfg: task.EnvConfig, num_envs: int, threads: int | None = None,
               agent=None):
    """`agent`: an agent of `mjx_flipper.agents` (default `agents.make()`, the paper's)."""
    self.cfg, self.n = cfg, num_envs
    self.agent = agent = agent if agent is not None else agents.make()
    self.threads = threads or os.cpu_count() or 1
    self.pool = concurrent.futures.ThreadPoolExecutor(self.threads)
    self.ids = world.Ids.of(world.build_model(cfg.world))
    self.models: list[mujoco.MjModel] = [None] * num_envs
    self.datas: list[mujoco.MjData] = [None] * num_envs
    self._tick = jax.jit(lambda t, e, m, f: train_tick.tick(cfg, agent, t, e, m, f),
                         donate_argnums=0)
    self._targets = jax.jit(task.flipper_targets)
    self._belts = world.track_surfacevel(cfg.speed, 0.0, cfg.world.robot)

  def _reset_world(self, i: int, stair: task.Stairs) -> None:
    s = _stair(stair, i, self.cfg.world.n_boxes)
    m = world.compile_with_stair(self.cfg.world, s)
    m.geom_surfacevel[self.ids.track_geoms] = self._belts
    d = mujoco.MjData(m)
    d.qpos[:7] = world.start_pose(s, self.cfg.world.robot)
    mujoco.mj_forward(m, d)
    self.models[i], self.datas[i] = m, d

  def init(self, key, stair: task.Stairs | None = None) -> Carry:
    """A fresh carry; `stair` (n,) fixes the first stairs instead of sampling them."""
    k_train, k_stair = jax.random.split(key)
    train = train_tick.init_train_state(self.cfg, self.agent, k_train, self.n)
    if stair is None:
      stair = randomize.sample_stairs(self.cfg, k_stair, self.n, train.counters.episodes)
    stair = jax.device_get(stair)
    for i in range(self.n):
      self._reset_world(i, stair)
    pos = np.stack([d.qpos[:3] for d in self.datas]).astype(np.float32)
    return Carry(train, task.init_env_state(jax.tree.map(jnp.asarray, stair), jnp.asarray(pos)))

  def _step_chunk(self, idx: range, ctrl: np.ndarray) -> None:
    for i in idx:
      m, d = self.models[i], self.datas[i]
      d.ctrl[:] = ctrl[i]
      sim.advance(m, d, self.cfg.substeps)

  def physics(self, env: task.EnvState) -> tuple[np.ndarray, np.ndarray]:
    """Steps every world one tick; returns sensordata (n, nsensordata) and finite (n,)."""
    ids = self.ids
    front, rear = (np.asarray(x) for x in self._targets(env))
    ctrl = np.zeros((self.n, self.models[0].nu))
    ctrl[:, ids.front_flipper_actuators] = np.deg2rad(front)[:, None]
    ctrl[:, ids.rear_flipper_actuators] = np.deg2rad(rear)[:, None]
    chunks = np.array_split(np.arange(self.n), self.threads)
    list(self.pool.map(lambda c: self._step_chunk(c, ctrl), [c for c in chunks if len(c)]))
    sensordata = np.stack([d.sensordata for d in self.datas]).astype(np.float32)
    finite = np.array([sim.healthy(d) for d in self.datas])
    return sensordata, finite

  def run(self, carry: Carry, n_ticks: int):
    """Advances `n_ticks` ticks; returns the carry and the stacked `Episodes` (n_ticks, n)."""
    train, env = carry
    records = []
    for _ in range(n_ticks):
      sensordata, finite = self.physics(env)
      meas = measure.from_sensordata(jnp.asarray(sensordata), self.ids)
      train, env, episodes, reset = self._tick(train, env, meas, jnp.asarray(finite))
      reset = np.asarray(reset)
      if reset.any():
        stair = jax.device_get(env.stair)
        for i in np.flatnonzero(reset):
          self._reset_world(i, stair)
      records.append(episodes)
    return Carry(train, env), jax.tree.map(lambda *x: jnp.stack(x), *records)

  # -- checkpoint ---------------------------------------------------------------------------
  SPEC = mujoco.mjtState.mjSTATE_INTEGRATION

  def physics_state(self, carry: Carry) -> dict:
    states = []
    for m, d in zip(self.models, self.datas):
      s = np.empty(mujoco.mj_stateSize(m, self.SPEC))
      mujoco.mj_getState(m, d, s, self.SPEC)
      states.append(s)
    return {"state": np.stack(states)}

  def restore(self, train, env, physics: dict) -> Carry:
    stair = jax.device_get(env.stair)
    for i in range(self.n):
      self._reset_world(i, stair)
      mujoco.mj_setState(self.models[i], self.datas[i], np.asarray(physics["state"][i]),
                         self.SPEC)
      mujoco.mj_forward(self.models[i], self.datas[i])
    return Carry(train, env)
