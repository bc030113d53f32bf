"""One per-user cache of compiled programs: JAX's persistent compilation cache and Warp's
CUDA kernel cache, so that a second run skips what the first one built.

`~/.cache/mjx_flipper/` (`$XDG_CACHE_HOME/mjx_flipper/` where set), or `$MJX_FLIPPER_CACHE`.
Only compiled code lives here, keyed by its inputs: deleting it costs time, never results.
"""

from __future__ import annotations

import os
from pathlib import Path
from mjx_flipper.io import errors

ENV = "MJX_FLIPPER_CACHE"


def cache_dir() -> Path:
  """The cache directory; `errors.InputError` where it, or what it must be made in, is a
  file (the compilers would fail on every program and keep going, minutes slower)."""
  if os.environ.get(ENV):
    d = Path(os.environ[ENV]).expanduser()
  else:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    d = Path(base) / "mjx_flipper"
  for p in (d, *d.parents):
    if p.exists():
      if not p.is_dir():
        raise errors.InputError(f"the cache dir {d}: {p} is a file, not a directory (set "
                                f"${ENV} to a directory)")
      break
  return d


def enable_jax_cache() -> Path:
  """Points JAX's persistent compilation cache at `cache_dir()/jax` (call before compiling)."""
  import jax
  d = cache_dir() / "jax"
  jax.config.update("jax_compilation_cache_dir", str(d))
  # Every program, however quick to compile: below JAX's 1 s default, the small programs of a
  # run's setup (about 20 ms each on 2 CPU cores) were compiled again on every start.
  jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
  return d


def enable_warp_cache() -> Path:
  """Points Warp's kernel cache at `cache_dir()/warp` (Warp adds its version below it) and
  returns the directory Warp uses. Warp reads the setting when it initialises, so call this
  before the first Warp kernel runs; once Warp runs, this changes nothing."""
  import warp
  from warp._src import context
  if context.runtime is None:
    warp.config.kernel_cache_dir = str(cache_dir() / "warp")
  # Setting it again after Warp initialised would drop the version it added: later modules
  # would be built anew into another directory (a second `Worlds` in one process did this).
  return Path(warp.config.kernel_cache_dir or cache_dir() / "warp")
