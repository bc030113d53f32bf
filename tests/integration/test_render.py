"""Headless rendering as a new user meets it: no DISPLAY, no MUJOCO_GL, only libOSMesa (or EGL)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from mjx_flipper.io import gl

ROOT = Path(__file__).resolve().parents[2]


def _python(code: str, tmp_path, **extra_env) -> subprocess.CompletedProcess:
  env = {k: v for k, v in os.environ.items()
         if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY", "WAYLAND_DISPLAY")}
  env.update(PYTHONPATH=str(ROOT), HOME=str(tmp_path), **extra_env)
  return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                        cwd=tmp_path, env=env, timeout=600)


def test_a_users_own_mujoco_gl_is_kept(tmp_path):
  res = _python("import os, mjx_flipper; print(os.environ['MUJOCO_GL'])", tmp_path,
                MUJOCO_GL="glfw")
  assert res.returncode == 0, res.stderr[-1500:]
  assert res.stdout.strip() == "glfw"


def test_headless_import_picks_what_the_machine_has(tmp_path):
  res = _python("import os, mjx_flipper; print(os.environ.get('MUJOCO_GL', 'unset'))", tmp_path)
  assert res.returncode == 0, res.stderr[-1500:]
  assert res.stdout.strip() == (gl.headless_choice() or "unset")


@pytest.mark.slow
@pytest.mark.skipif(gl.headless_choice() is None, reason="no libOSMesa or EGL on this machine")
def test_gym_env_renders_headless_and_passes_the_checker_with_rendering(tmp_path):
  code = """
import gymnasium, numpy as np
from gymnasium.utils.env_checker import check_env
import mjx_flipper.envs.gym
from mjx_flipper.core import spec, task
env = gymnasium.make("FlipperStairs-v0", render_mode="rgb_array",
                     cfg=task.EnvConfig(state=spec.TINY))
env.reset(seed=0)
frame = env.render()
assert frame.shape == (240, 320, 3) and frame.dtype == np.uint8, frame.shape
assert frame.std() > 5, "a blank frame"
check_env(gymnasium.make("FlipperStairs-v0", render_mode="rgb_array",
                         cfg=task.EnvConfig(state=spec.TINY)).unwrapped)
print("rendered", frame.shape)
"""
  res = _python(code, tmp_path)
  assert res.returncode == 0, res.stderr[-3000:]
  assert "rendered (240, 320, 3)" in res.stdout


def test_rendering_without_any_backend_is_one_line_naming_what_to_install(tmp_path):
  code = ("import ctypes.util, sys; ctypes.util.find_library = lambda name: None\n"
          "import gymnasium, mjx_flipper.envs.gym\n"
          "try:\n"
          "  gymnasium.make('FlipperStairs-v0', render_mode='rgb_array')\n"
          "except mjx_flipper.io.gl.RenderError as e:\n"
          "  print('refused:', e); sys.exit(3)\n")
  res = _python(code, tmp_path)
  assert res.returncode == 3, res.stderr[-1500:]
  assert "libosmesa6" in res.stdout and "MUJOCO_GL=egl" in res.stdout
