"""What the robot can climb: single steps and walls against fixed flipper poses and scripted
flipper sequences, in C MuJoCo (`benchmarks/capability_map.py` maps it; the physics tests
assert it).

A run starts the robot on the floor `world.START_GAP` before a single step of `rise` m (one box,
a 4 m landing), drives forward at the operator's speed and ends at the goal (base past the
edge + `world.GOAL_MARGIN`), at a tip-over (the task's rule) or after `seconds`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from mjx_flipper.core import reward, robot, spec, world
from mjx_flipper.physics import sim
from terrains import stairs as stairs_lib

# Every pose of the 5 x 5 action set, and the paper's baseline.
POSES = tuple((f, r) for f in spec.FLIPPER_ANGLES for r in spec.FLIPPER_ANGLES) + ((45.0, 45.0),)
RISES = tuple(np.round(np.arange(0.05, 0.501, 0.05), 2)) + (0.6, 1.0)  # 0.6 / 1.0 m: walls.
TREAD = 0.3  # Of the single step (one box: only its rise matters).
OUTCOMES = ("success", "stall", "tip")
STALL_S, STALL_M = 10.0, 0.02  # No 2 cm of progress in 10 s: stuck.
CLIMB_SLACK = 0.05  # m: a success's base ends at least the step's rise less this above its start.


def front_up_rear_push(approach=(40.0, 20.0), push=(0.0, -40.0), rear_up_deg: float = 30.0,
                       flat_x: float = 0.35) -> sim.Controller:
  """The scripted climb of a single step at x = 0, by what the robot senses (pitch, position):
  approach with the front flippers up (they meet the edge and lift the nose), and once the
  nose is up `rear_up_deg` the front flippers press on the top while the rear ones push the
  back up; flat once the base is `flat_x` past the edge."""
  phase = {"k": 0}

  def controller(t, meas):
    if phase["k"] == 0 and meas.pitch > rear_up_deg:
      phase["k"] = 1
    if phase["k"] == 1 and meas.pos[0] > flat_x:
      phase["k"] = 2
    return sim.Command(*((approach, push, (0.0, 0.0))[phase["k"]]))
  return controller


SEQUENCES: dict[str, Callable[[], sim.Controller]] = {
    "front-up/rear-push/flatten": front_up_rear_push,
}


def single_step(rise: float, controller: sim.Controller, seconds: float = 40.0,
                x_offset: float = 0.0, yaw_deg: float = 0.0,
                robot_cfg: robot.RobotConfig = world.DEFAULT_ROBOT) -> dict:
  """One climb of a single step: {"outcome", "rise", "max_z", "final_x"}.

  A run whose base has moved less than STALL_M (x or z) in the last STALL_S s is a stall
  and ends there: the robot is stuck, rocking or teetering, and the rest of the 40 s would
  only cost time."""
  history: list[tuple[float, float]] = []

  def stalled(m) -> bool:
    history.append((float(m.pos[0]), float(m.pos[2])))
    window = int(STALL_S / 0.1)
    if len(history) <= window:
      return False
    recent = np.array(history[-window:])
    return bool(np.all(recent.max(0) - recent.min(0) < STALL_M))

  stair = stairs_lib.stairs(1, rise, TREAD)
  cs = sim.CpuSim(stair, world.WorldConfig(robot=robot_cfg, n_boxes=stair.n_boxes),
                  x_offset=x_offset, yaw=np.deg2rad(yaw_deg))
  limits = reward.RewardConfig()
  tr = cs.run(controller, seconds,
              stop=lambda m: cs.reached_goal(m) or sim.tipped(m, limits) or stalled(m))
  last = cs.measurement()
  tipped = bool(np.any(reward.tipped(limits, tr.roll, tr.pitch))) or sim.tipped(last, limits)
  # A climb is a climb: past the goal with the base risen by the step (a robot that slid along
  # a wall and round its end is past the goal at floor height).
  climbed = cs.reached_goal(last) and last.pos[2] - tr.pos[0, 2] > rise - CLIMB_SLACK
  outcome = "tip" if tipped else ("success" if climbed else "stall")
  return dict(outcome=outcome, rise=float(rise), max_z=float(tr.pos[:, 2].max()),
              final_x=float(last.pos[0]))


def pose_run(args) -> dict:
  """Pool worker: (name, rise, x_offset, yaw_deg, friction) -> the row of one run."""
  name, rise, x_offset, yaw_deg, friction = args
  robot_cfg = dataclasses.replace(world.DEFAULT_ROBOT, friction=friction)
  if name in SEQUENCES:
    controller = SEQUENCES[name]()
  else:
    front, rear = (float(v) for v in name.split("/"))
    controller = sim.fixed(front, rear)
  return dict(pose=name, x_offset=x_offset, yaw_deg=yaw_deg, friction=friction,
              **single_step(rise, controller, x_offset=x_offset, yaw_deg=yaw_deg,
                            robot_cfg=robot_cfg))


def pose_name(front: float, rear: float) -> str:
  return f"{front:g}/{rear:g}"


def highest_climbed(rows: list[dict]) -> dict[str, float]:
  """Per pose, the highest rise climbed with every lower rise climbed too (0 if none)."""
  out = {}
  for name in dict.fromkeys(r["pose"] for r in rows):
    best = 0.0
    for r in sorted((r for r in rows if r["pose"] == name), key=lambda r: r["rise"]):
      if r["outcome"] != "success":
        break
      best = r["rise"]
    out[name] = best
  return out
