"""mjx_flipper: learned flipper control for a crawler robot on MuJoCo XLA."""

import os as _os

# XLA on CPU can hang at random inside chained MJX steps (all threads idle) with its
# concurrency-optimized scheduler; turning it off fixed it (probe, jax 0.10.2). This must be set
# before JAX starts its CPU backend, so it lives at the package's import. Harmless on GPU.
_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"
if _FLAG.split("=")[0] not in _os.environ.get("XLA_FLAGS", ""):
  _os.environ["XLA_FLAGS"] = (_os.environ.get("XLA_FLAGS", "") + " " + _FLAG).strip()

# mujoco reads MUJOCO_GL once, at its import: choose the headless GL backend before any module
# of ours imports it (EGL on a GPU, else OSMesa; a user's own MUJOCO_GL is kept).
from mjx_flipper.io import gl as _gl  # noqa: E402

_gl.choose()

__version__ = "0.1.0"

# Named here, where every module (and the import-light CLIs) can read them without MuJoCo.
DRIVE_SPEED = 0.3  # m/s: the operator's "go forward", in training, evaluation and drive.
FIXED_BASELINE_DEG = 45.0  # The paper's baseline holds both flipper pairs here.


def register_gym_env() -> None:
  """Registers `FlipperStairs-v0` with Gymnasium (`mjx_flipper.envs.gym`), once; done at import, so
  `import mjx_flipper` is enough for `gymnasium.make`. The env's module (MuJoCo, JAX) loads
  only when an env is made."""
  try:
    import gymnasium
  except ImportError:  # Gymnasium is a dependency; a trimmed install still imports.
    return
  if "FlipperStairs-v0" not in gymnasium.registry:
    gymnasium.register(id="FlipperStairs-v0", entry_point="mjx_flipper.envs.gym:FlipperStairsEnv",
                       max_episode_steps=None)


register_gym_env()
