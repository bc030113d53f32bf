"""One C MuJoCo episode of a controller on a stair, under the training episode's rules: the
one rollout behind eval's tables, the held-out suite and its baselines."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from mjx_flipper.core import task
from mjx_flipper.evaluation import metrics
from mjx_flipper.physics import sim


class Episode(NamedTuple):
  success: bool  # reached the goal without tipping over
  tipped: bool
  time: float  # s, when it ended
  t: np.ndarray  # (k,) s, the control ticks after the start
  omega: np.ndarray  # (k,) deg/s, the pseudo angular velocity (eq. 8)
  E: float  # its expectation (eq. 9)
  V: float  # its variance (eq. 10)


def episode(cs: sim.CpuSim, controller, cfg: task.EnvConfig = task.EnvConfig(),
            observer=None) -> Episode:
  """`controller` (a `sim.Controller`) from the start of the fresh world `cs` (a stair, the
  robot's start pose) until the goal, a tip-over or `cfg`'s time limit, at `cfg`'s control
  step. `observer(data)` sees every control period (a video's frames)."""
  tipped = lambda m: sim.tipped(m, cfg.reward)
  tr = cs.run(controller, cfg.episode_time, cfg.control_dt,
              stop=lambda m: cs.reached_goal(m) or tipped(m), observer=observer)
  last = cs.measurement()
  omega = metrics.pseudo_angular_velocity(tr.roll, tr.pitch, cfg.control_dt)
  return Episode(bool(cs.reached_goal(last) and not tipped(last)), bool(tipped(last)),
                 float(tr.t[-1]), tr.t[1:], omega, metrics.expectation(omega),
                 metrics.variance(omega))
