"""The suite touches only its tmp_path, the clone and a temporary HOME.

HOME points at a fresh temporary dir for this process and every CLI it starts, so nothing a
user or an earlier run left in `~` can make a test pass. Compiled programs (JAX's persistent
cache, Warp's kernels) are kept in the clone's `.cache/` (git-ignored) through
`MJX_FLIPPER_CACHE`: MJX compiles slowly on CPU, and a cache changes time, never results.
"""

import atexit
import os
import shutil
import sys
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_HOME = tempfile.mkdtemp(prefix="mjx_flipper_test_home_")
os.environ["HOME"] = _HOME
atexit.register(shutil.rmtree, _HOME, ignore_errors=True)
os.environ.pop("XDG_CACHE_HOME", None)
os.environ["MPLCONFIGDIR"] = os.path.join(_HOME, ".config", "matplotlib")
os.environ.setdefault("MJX_FLIPPER_CACHE", str(ROOT / ".cache"))

import mjx_flipper  # noqa: E402,F401  Sets the XLA CPU flag and the GL backend before JAX/mujoco.
from mjx_flipper.io import cache  # noqa: E402

cache.enable_jax_cache()


@pytest.fixture
def run_main(capsys):
  """Calls a CLI's `main(argv)` in this process: (exit code, stdout, stderr). Cheaper than an
  interpreter per case; argparse's SystemExit is an exit code as the shell would see it."""
  def run(main, *argv):
    try:
      rc = main([str(a) for a in argv])
    except SystemExit as e:
      if isinstance(e.code, str):
        print(e.code, file=sys.stderr)
        rc = 1
      else:
        rc = e.code or 0
    captured = capsys.readouterr()
    return rc, captured.out, captured.err
  return run


def _suite_row(family, direction, rise, passing, greedy, **extra):
  """A held-out suite row (`heldout.evaluate`'s) where the poses in `passing` pass (E 10),
  greedy as given (E 5), and `extra` sets any other column."""
  from mjx_flipper.evaluation import heldout
  r = dict(family=family, direction=direction, n_steps=1, rise=rise, tread=0.3)
  for p in heldout.POSES:
    r[p], r[f"{p}:E"], r[f"{p}:V"] = p in passing, 10.0, 1.0
  r.update(fixed45=False, scripted=False, sequence=False, untrained=False, greedy=greedy,
           best_of_K=greedy, **{"greedy:E": 5.0, "greedy:V": 0.5})
  r.update(extra)
  r["oracle"] = any(r[p] for p in heldout.BASELINES + heldout.TABLE_POLICIES)
  return r


@pytest.fixture
def suite_row():
  """Builds held-out suite rows by hand: `suite_row(family, direction, rise, passing, greedy,
  **extra)`."""
  return _suite_row
