"""Picks MuJoCo's OpenGL backend for offscreen rendering before `mujoco` is first imported.

`mujoco` reads `MUJOCO_GL` once, at its import, so this runs at `import mjx_flipper` (every
entry point that renders imports the package first). A user's own `MUJOCO_GL` always wins.
With a display, GLFW (MuJoCo's default) works and nothing is set. Headless: EGL where a GPU
and libEGL are present, else OSMesa where libOSMesa is installed, else nothing is set and
`require_offscreen` gives the one-line hint when something asks to render.
"""

from __future__ import annotations

import ctypes.util
import glob
import os
import sys

HINT = ("install libosmesa6 (apt-get install libosmesa6) for headless rendering, "
        "or set MUJOCO_GL=egl on a machine with a GPU")


class RenderError(RuntimeError):
  """No usable OpenGL backend: one line for the user."""


def _gpu_present() -> bool:
  return os.path.exists("/dev/nvidia0") or bool(glob.glob("/dev/dri/renderD*"))


def headless_choice() -> str | None:
  """The backend a headless machine should use ("egl" / "osmesa"), or None if it has none."""
  # EGL needs libEGL and a GL library beside it (PyOpenGL loads both when mujoco is imported).
  gl_lib = ctypes.util.find_library("OpenGL") or ctypes.util.find_library("GL")
  if _gpu_present() and ctypes.util.find_library("EGL") and gl_lib:
    return "egl"
  if ctypes.util.find_library("OSMesa"):
    return "osmesa"
  return None


def choose() -> str | None:
  """Sets MUJOCO_GL (and PyOpenGL's platform) when the user has not and there is no display;
  returns the backend in effect ("" for MuJoCo's default GLFW, None for none usable)."""
  if "MUJOCO_GL" in os.environ:
    return os.environ["MUJOCO_GL"]
  if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY") or sys.platform != "linux":
    return ""
  if "mujoco" in sys.modules:  # Too late to choose: mujoco has read its (empty) setting.
    return None
  backend = headless_choice()
  if backend is not None:
    os.environ["MUJOCO_GL"] = backend
    os.environ.setdefault("PYOPENGL_PLATFORM", backend)
  return backend


def require_offscreen() -> None:
  """Raises RenderError (one line, with what to install) unless offscreen rendering can work."""
  backend = choose()
  if backend is None:
    if "mujoco" in sys.modules and headless_choice() is not None:
      raise RenderError("mujoco was imported before mjx_flipper, with no display and MUJOCO_GL "
                        f"unset: set MUJOCO_GL={headless_choice()} or import mjx_flipper first")
    raise RenderError(f"no OpenGL backend for headless rendering: {HINT}")
  if backend == "osmesa" and ctypes.util.find_library("OSMesa") is None:
    raise RenderError(f"MUJOCO_GL=osmesa but libOSMesa is not installed: {HINT}")
