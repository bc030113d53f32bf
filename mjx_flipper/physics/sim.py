"""Plain MuJoCo (C, CPU) simulation of one robot on one stair, with a controller callback.

`advance` is the one way C MuJoCo is stepped here (the C training backend, this simulator,
the Gymnasium env and drive all call it), `measure.healthy` the one sanity check.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, NamedTuple

import mujoco
import numpy as np

import mjx_flipper
from mjx_flipper.core import measure, reward, world
from terrains import stairs as stairs_lib

_NO_SENSORS = int(mujoco.mjtDisableBit.mjDSBL_SENSOR)


def advance(model: mujoco.MjModel, data: mujoco.MjData, nstep: int) -> None:
  """`nstep` physics steps; sensors are computed on the last only, as MJX reads them once per
  tick (sensors do not act on the dynamics, so the trajectory is the same)."""
  if nstep > 1:
    model.opt.disableflags |= _NO_SENSORS
    mujoco.mj_step(model, data, nstep=nstep - 1)
    model.opt.disableflags &= ~_NO_SENSORS
  mujoco.mj_step(model, data)


def healthy(data: mujoco.MjData) -> bool:
  return bool(measure.healthy(data.qpos, data.qvel))


class Command(NamedTuple):
  """What a controller asks for: flipper angles (deg) and the operator's drive command."""

  front_deg: float
  rear_deg: float
  speed: float = mjx_flipper.DRIVE_SPEED  # m/s, forward.
  yaw_rate: float = 0.0  # rad/s, positive turns left.


Controller = Callable[[float, measure.Measurement], Command]


@dataclasses.dataclass
class Trace:
  """What happened in a run, sampled every control period.

  Attributes:
    t: times (n,), s.  pos: base positions (n, 3).  roll, pitch, yaw: (n,) deg.
  """

  t: np.ndarray
  pos: np.ndarray
  roll: np.ndarray
  pitch: np.ndarray
  yaw: np.ndarray


class CpuSim:
  """A robot on a stair stepped by C MuJoCo.

  A fresh model is compiled per stair (`world.compile_with_stair`).
  """

  def __init__(self, stair: stairs_lib.Stair, cfg: world.WorldConfig = world.WorldConfig(),
               x_offset: float = 0.0, yaw: float = 0.0):
    self.stair = stair
    self.cfg = cfg = dataclasses.replace(cfg, n_boxes=stair.n_boxes)
    self.model = world.compile_with_stair(cfg, stair)
    self.ids = world.Ids.of(self.model)
    self.data = mujoco.MjData(self.model)
    self.data.qpos[:7] = world.start_pose(stair, cfg.robot, x_offset, yaw)
    mujoco.mj_forward(self.model, self.data)

  def apply(self, cmd: Command) -> None:
    d, ids = self.data, self.ids
    self.model.geom_surfacevel[ids.track_geoms] = world.track_surfacevel(
        cmd.speed, cmd.yaw_rate, self.cfg.robot)
    d.ctrl[ids.front_flipper_actuators] = np.deg2rad(cmd.front_deg)
    d.ctrl[ids.rear_flipper_actuators] = np.deg2rad(cmd.rear_deg)

  def advance(self, nstep: int) -> None:
    advance(self.model, self.data, nstep)

  def measurement(self) -> measure.Measurement:
    return measure.from_sensordata(self.data.sensordata.copy(), self.ids)

  def run(self, controller: Controller, duration: float, control_dt: float = 0.1,
          stop: Callable[[measure.Measurement], bool] | None = None,
          observer: Callable[[mujoco.MjData], None] | None = None) -> Trace:
    """Steps for `duration` s, asking `controller` every `control_dt` s; returns the trace.

    `observer(data)`, if given, is called after every control period (e.g. to render a frame).
    """
    n_sub = max(1, round(control_dt / self.model.opt.timestep))
    rows = []
    for _ in range(int(round(duration / control_dt))):
      meas = self.measurement()
      rows.append((self.data.time, meas.pos, meas.roll, meas.pitch, meas.yaw))
      if stop is not None and stop(meas):
        break
      self.apply(controller(self.data.time, meas))
      self.advance(n_sub)
      if observer is not None:
        observer(self.data)
    t, pos, roll, pitch, yaw = (np.array(c) for c in zip(*rows))
    return Trace(t, pos, roll, pitch, yaw)

  def reached_goal(self, meas: measure.Measurement) -> bool:
    return bool(meas.pos[0] > world.goal_x(self.stair.last_edge))


def tipped(meas: measure.Measurement, limits) -> bool:
  """Whether roll or pitch is past `limits` (a `reward.RewardConfig`): the episode's tip-over."""
  return bool(reward.tipped(limits, meas.roll, meas.pitch))


def fixed(front_deg: float = mjx_flipper.FIXED_BASELINE_DEG,
          rear_deg: float = mjx_flipper.FIXED_BASELINE_DEG,
          speed: float = mjx_flipper.DRIVE_SPEED) -> Controller:
  """The paper's baseline: flippers held at fixed angles, driving forward."""
  return lambda t, meas: Command(front_deg, rear_deg, speed)
