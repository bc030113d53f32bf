"""Offscreen MP4 recording of a C MuJoCo run (mujoco.Renderer + imageio's ffmpeg writer).

Headless machines need an OpenGL backend: `MUJOCO_GL=osmesa` (Debian: libosmesa6) or `egl`,
picked by `mjx_flipper.io.gl` when the user has set none.
"""

from __future__ import annotations

import os
from pathlib import Path

from mjx_flipper.io import gl, outdir

# No OpenGL backend or no MP4 writer: one line for the user.
VideoError = gl.RenderError


# imageio starts ffmpeg (writing and reading) with a preexec_fn (its own process group, so
# Ctrl-C reaches only us), which runs fork handlers: JAX's warns that a fork of a threaded
# process may deadlock. Without it a Ctrl-C stops ffmpeg too, and `Recorder.abort` drops the
# partial file.
os.environ.setdefault("IMAGEIO_FFMPEG_NO_PREVENT_SIGINT", "1")


def ensure_backend() -> None:
  """Raises VideoError (one line, what to install) unless offscreen rendering can work; the
  backend itself was picked at `import mjx_flipper`, before mujoco (`mjx_flipper.io.gl`)."""
  gl.require_offscreen()


class Recorder:
  """Renders frames from the model's "side" camera (it follows the robot) into an MP4."""

  def __init__(self, model, path: Path, fps: int = 20, size=(480, 640)):
    ensure_backend()
    try:
      import mujoco
      self.renderer = mujoco.Renderer(model, *size)
    except Exception as e:  # GL load errors come in many types.
      raise VideoError(f"cannot render offscreen ({type(e).__name__}: {e}); {gl.HINT}") from None
    try:
      import imageio.v2 as imageio
    except ImportError:
      raise VideoError("video needs imageio: pip install 'mjx_flipper[video]'") from None
    self.path = Path(path)
    self.path.parent.mkdir(parents=True, exist_ok=True)
    # Written beside the target and renamed over it only when complete: an earlier video of
    # that name survives a run that fails or is stopped.
    self.partial = outdir.partial(self.path)
    self.writer = imageio.get_writer(str(self.partial), fps=fps, codec="libx264",
                                     macro_block_size=16, quality=6)
    self.frames = 0

  def add(self, data) -> None:
    self.renderer.update_scene(data, camera="side")
    self.writer.append_data(self.renderer.render())
    self.frames += 1

  def close(self) -> None:
    self.writer.close()
    self.renderer.close()
    os.replace(self.partial, self.path)

  def abort(self) -> None:
    """Drops the unfinished video (the run failed or was stopped)."""
    try:
      self.writer.close()
    finally:
      self.renderer.close()
      self.partial.unlink(missing_ok=True)

  def __enter__(self) -> Recorder:
    return self

  def __exit__(self, exc_type, exc, tb) -> None:
    # Any exception, Ctrl-C included, drops the partial video; an earlier file of that name stays.
    self.close() if exc_type is None else self.abort()


def count_frames(path: Path) -> int:
  import imageio.v2 as imageio
  with imageio.get_reader(str(path)) as reader:
    return sum(1 for _ in reader)
