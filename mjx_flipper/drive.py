"""Drive by direction while the flippers move themselves: `python -m mjx_flipper.drive --help`.

The operator owns only the direction (forward/back speed and turning); at each 0.3 m decision
the flippers follow the learned table (`auto`) or stay at 45 deg (`fixed`). Interactive in the
MuJoCo viewer, or headless with a scripted operator, optionally recorded to MP4.

Viewer keys: up/down = forward/back, left/right = turn, space = stop, F = auto/fixed flippers.
Script: "forward 5s; left 1s; forward 10s" (commands forward, back, left, right, stop).
"""

from __future__ import annotations

import contextlib
import re
import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np

from mjx_flipper import DRIVE_SPEED as SPEED
from mjx_flipper import FIXED_BASELINE_DEG
from mjx_flipper.evaluation import paper
from mjx_flipper.io import errors, outdir
from terrains import catalog

TURN = 0.6  # rad/s of a turn command (in place).
COMMANDS = {"forward": (SPEED, 0.0), "back": (-SPEED, 0.0), "left": (0.0, TURN),
            "right": (0.0, -TURN), "stop": (0.0, 0.0)}


MIN_STEP_S, MAX_STEP_S = 0.1, 3600.0  # One control tick; an hour, not a typo that never ends.
PHYSICS_HZ = 200  # Steps per second of the robot's 5 ms time step (robot_v4.RobotConfigV4.timestep).
# Frame rates that divide the physics rate, so a video runs at the simulated time's pace.
FPS_CHOICES = tuple(f for f in range(1, PHYSICS_HZ + 1) if PHYSICS_HZ % f == 0)


class ScriptError(ValueError):
  pass


class Segment(NamedTuple):
  command: str
  seconds: float


def parse_script(text: str) -> list[Segment]:
  """ "forward 5s; left 1s" -> [Segment('forward', 5.0), Segment('left', 1.0)]."""
  segments = []
  for part in re.split(r"[;\n]", text):
    part = part.strip()
    if not part or part.startswith("#"):
      continue
    m = re.fullmatch(r"([a-z]+)\s+([0-9]*\.?[0-9]+)\s*s?", part.lower())
    if not m or m.group(1) not in COMMANDS:
      raise ScriptError(f"bad script step {part!r}: use e.g. 'forward 5s' with one of "
                        f"{', '.join(COMMANDS)}")
    if not MIN_STEP_S <= float(m.group(2)) <= MAX_STEP_S:
      raise ScriptError(f"bad script step {part!r}: a step lasts {MIN_STEP_S:g} s (one control "
                        f"tick) to {MAX_STEP_S:g} s")
    segments.append(Segment(m.group(1), float(m.group(2))))
  if not segments:
    raise ScriptError("the script is empty")
  return segments


def terrain(name: str, seed: int = 0):
  if name in catalog.names():  # Climbed, or descended where that is all a family does (drops).
    return paper.stair_for(name, catalog.directions(name)[0], seed)
  path = Path(name)
  if not path.exists():
    raise ScriptError(f"--terrain {name!r}: not one of {', '.join(catalog.names())} and no such file")
  return paper.lidar_stair("climb", path)  # A user's point cloud.


class Operator:
  """Turns operator commands + the flipper controller into `sim.Command`s."""

  def __init__(self, controller, fixed_deg: float = FIXED_BASELINE_DEG):
    self.controller, self.fixed_deg = controller, fixed_deg
    self.auto = controller is not None
    self.speed, self.yaw_rate = SPEED, 0.0

  def __call__(self, t, meas):
    from mjx_flipper.physics import sim
    if self.auto:
      self.controller.speed, self.controller.yaw_rate = self.speed, self.yaw_rate
      return self.controller(t, meas)
    return sim.Command(self.fixed_deg, self.fixed_deg, self.speed, self.yaw_rate)


def run_script(stair, segments, controller, record: Path | None = None, fps: int = 20):
  """Runs the script headless; returns (sim, frames written)."""
  from mjx_flipper.physics import sim
  cs = sim.CpuSim(stair)
  op = Operator(controller)
  recorder = None
  if record is not None:
    from mjx_flipper.io import video
    recorder = video.Recorder(cs.model, record, fps)
  control_dt = 0.1
  dt = cs.model.opt.timestep
  per_frame = max(1, round(1.0 / (fps * dt)))  # Physics steps between frames (fps divides it).
  next_control, step = 0.0, 0
  import sys

  from tqdm import tqdm
  total = sum(round(seg.seconds / dt) for seg in segments)
  # Rendering takes about a minute for a 20 s script on 2 cores: a bar where someone watches.
  bar = tqdm(total=round(total * dt, 1), unit="sim s", desc=f"recording {record}" if record
             else "driving", disable=not sys.stderr.isatty(), bar_format="{l_bar}{bar}| "
             "{n:.1f}/{total:.1f} sim s [{elapsed}<{remaining}]")
  with recorder or contextlib.nullcontext(), bar:
    for seg in segments:
      op.speed, op.yaw_rate = COMMANDS[seg.command]
      for _ in range(round(seg.seconds / dt)):  # The script's own duration, whatever the fps.
        if cs.data.time >= next_control - 1e-9:
          cs.apply(op(cs.data.time, cs.measurement()))
          next_control += control_dt
          bar.update(control_dt)
        cs.advance(1)
        step += 1
        if recorder and step % per_frame == 0:
          recorder.add(cs.data)
  return cs, (recorder.frames if recorder else 0)


def interactive(stair, controller) -> None:  # pragma: no cover - needs a display.
  import time

  import mujoco
  import mujoco.viewer

  from mjx_flipper.physics import sim
  cs = sim.CpuSim(stair)
  op = Operator(controller)
  op.speed = 0.0
  keys = {265: (SPEED, 0.0), 264: (-SPEED, 0.0), 263: (0.0, TURN), 262: (0.0, -TURN),
          32: (0.0, 0.0)}

  def on_key(code):
    if code in keys:
      op.speed, op.yaw_rate = keys[code]
    elif code == ord("F") and controller is not None:
      op.auto = not op.auto

  with mujoco.viewer.launch_passive(cs.model, cs.data, key_callback=on_key) as v:
    while v.is_running():
      start = time.time()
      cs.apply(op(cs.data.time, cs.measurement()))
      cs.advance(20)
      if hasattr(v, "set_texts") and controller is not None and controller.decisions:
        _, s, a = controller.decisions[-1]
        q = np.round(controller.q[s], 2)
        v.set_texts((None, mujoco.mjtGridPos.mjGRID_TOPLEFT,
                     f"{'auto' if op.auto else 'fixed'}  state {s}  action {a}",
                     f"Q {q.max():.2f} (min {q.min():.2f})"))
      v.sync()
      time.sleep(max(0.0, 0.1 - (time.time() - start)))


def _has_display() -> bool:
  import os
  return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


@errors.one_line
def main(argv=None) -> int:
  from mjx_flipper.evaluation import policy
  from mjx_flipper.io import video
  from mjx_flipper.training import checkpoint, policy_files
  from mjx_flipper.training.flags import Parser, positive_int
  p = Parser(prog="python -m mjx_flipper.drive", description=__doc__.splitlines()[0])
  p.add_argument("--checkpoint", type=Path, default=None, help="training output dir")
  p.add_argument("--terrain", default="multi-step",
                 help=f"{', '.join(catalog.names())} or a point-cloud FILE (default multi-step)")
  p.add_argument("--fixed", action="store_true", help="start with flippers fixed at 45 deg")
  p.add_argument("--script", default=None, help='headless operator, e.g. "forward 5s; left 1s"')
  p.add_argument("--script-file", type=Path, default=None)
  p.add_argument("--record", type=Path, default=None, metavar="FILE.mp4",
                 help="render the run offscreen to this MP4 (needs --script)")
  p.add_argument("--fps", type=positive_int, default=20)
  p.add_argument("--overwrite", action="store_true",
                 help="replace an existing --record file (only once the new video is complete)")
  a = p.parse_args(argv)
  try:
    if a.script and a.script_file:
      raise ScriptError("give --script or --script-file, not both")
    if a.record and a.fps not in FPS_CHOICES:
      raise ScriptError(f"--fps {a.fps}: the video must divide the {PHYSICS_HZ} Hz physics; "
                        f"use one of {', '.join(map(str, FPS_CHOICES))}")
    try:
      text = a.script_file.read_text() if a.script_file else a.script
    except UnicodeDecodeError:
      raise ScriptError(f"--script-file {a.script_file}: not a text file") from None
    segments = parse_script(text) if text is not None else None
    if a.record and segments is None:
      raise ScriptError("--record needs a --script (headless run)")
    if a.record and a.record.suffix.lower() != ".mp4":
      raise ScriptError(f"--record {a.record}: the video is written as MP4; name it *.mp4")
    if a.record and a.record.is_dir():
      raise ScriptError(f"--record {a.record} is a directory")
    if a.record and (a.record.exists() or a.record.is_symlink()) and not a.overwrite:
      raise ScriptError(f"--record {a.record} exists; pass --overwrite to replace it")
    # Before the run: ffmpeg would fail only at the first frame, in many lines.
    if a.record and outdir.creatable(a.record) is None:
      raise ScriptError(f"--record {a.record}: cannot write there (no writable directory)")
    if a.record:
      video.ensure_backend()  # After the flags: their errors are the user's to fix first.
    if segments is None and not _has_display():
      raise ScriptError("no display for the viewer; run headless with --script (and "
                        "--record FILE.mp4 for a video)")
    stair = terrain(a.terrain)
    controller = None
    if not a.fixed:
      controller = policy.Controller(policy_files.load_policy(a.checkpoint or policy_files.newest_run()))
    if segments is None:
      interactive(stair, controller)
      return 0
    cs, frames = run_script(stair, segments, controller, a.record, a.fps)
  except (ScriptError, paper.EvalError, checkpoint.CheckpointError, video.VideoError,
          OSError) as e:
    print(f"error: {e}", file=sys.stderr)
    return 2
  m = cs.measurement()
  print(f"t {cs.data.time:.1f} s, base at x {m.pos[0]:.2f} z {m.pos[2]:.2f} m, goal "
        f"{'reached' if cs.reached_goal(m) else 'not reached'}"
        + (f", {frames} frames -> {a.record}" if a.record else ""))
  return 0


if __name__ == "__main__":
  sys.exit(main())
