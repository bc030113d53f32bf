"""Offscreen MP4 recording of a C MuJoCo run (mujoco.Renderer + imageio's ffmpeg writer).

Headless machines need an OpenGL backend: `MUJOCO_GL=osmesa` (Debian: libosmesa6) or `egl`.
`ensure_backend` picks osmesa when nothing is set and no display exists.
"""

from __future__ import annotations

import os
from pathlib import Path


class VideoError(RuntimeError):
  """No OpenGL backend or no MP4 writer: one line for the user."""


HINT = "install libosmesa6 (apt-get install libosmesa6) and set MUJOCO_GL=osmesa, or use MUJOCO_GL=egl"


def ensure_backend() -> None:
  """Picks osmesa on a machine without a display; call before mujoco is imported.

  Raises VideoError when osmesa is picked but its library is missing: `import mujoco` would
  otherwise fail inside PyOpenGL with an AttributeError before any hint could be given.
  """
  if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "osmesa"
  if os.environ.get("MUJOCO_GL") == "osmesa":
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    import ctypes.util
    if ctypes.util.find_library("OSMesa") is None:
      raise VideoError(f"no OSMesa library for headless video: {HINT}")


def backend_ready(argv, flag: str) -> bool:
  """For a CLI that renders when `flag` is in `argv`: picks the backend before mujoco is
  imported (it reads MUJOCO_GL once); prints the one-line error and returns False if none."""
  if flag not in argv:
    return True
  try:
    ensure_backend()
  except VideoError as e:
    import sys
    print(f"error: {e}", file=sys.stderr)
    return False
  return True


class Recorder:
  """Renders frames from the model's "side" camera (it follows the robot) into an MP4."""

  def __init__(self, model, path: Path, fps: int = 20, size=(480, 640)):
    ensure_backend()
    try:
      import mujoco
      self.renderer = mujoco.Renderer(model, *size)
    except Exception as e:  # GL load errors come in many types.
      raise VideoError(f"cannot render offscreen ({type(e).__name__}: {e}); {HINT}") from None
    try:
      import imageio.v2 as imageio
    except ImportError:
      raise VideoError("video needs imageio: pip install 'mjx_flipper[video]'") from None
    self.path = Path(path)
    self.path.parent.mkdir(parents=True, exist_ok=True)
    self.writer = imageio.get_writer(str(self.path), fps=fps, codec="libx264",
                                     macro_block_size=16, quality=6)
    self.frames = 0

  def add(self, data) -> None:
    self.renderer.update_scene(data, camera="side")
    self.writer.append_data(self.renderer.render())
    self.frames += 1

  def close(self) -> None:
    self.writer.close()
    self.renderer.close()


def count_frames(path: Path) -> int:
  import imageio.v2 as imageio
  with imageio.get_reader(str(path)) as reader:
    return sum(1 for _ in reader)
