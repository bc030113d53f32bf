"""Build MuJoCo Warp's CUDA kernels for a training run on a machine without a GPU:
`python -m mjx_flipper.prebuild --arch 90 [train flags]`.

A bare GPU machine spends most of its first minute building MuJoCo Warp's CUDA kernels
(benchmarks/RESULTS.md, the GPU cold start). Warp compiles CUDA with NVRTC, which needs no GPU, and its
kernel cache keys each binary by the module's content hash, the launch's block size and the
GPU architecture: a binary built here is the one a GPU of that architecture would build for
the same Warp, model and flags, and one that does not match is never loaded (Warp builds its
own). So this runs one control tick of the training program (the flags given, as `train`
reads them) on Warp's CPU device and, at each kernel launch, compiles that kernel's module as
it is at that moment for each asked architecture, as CUBIN and as PTX (Warp picks one by the
GPU's driver), into the per-user cache (`mjx_flipper.io.cache`) that a GPU run reads.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import contextlib
import inspect
import os
import sys
import tempfile
import time
import types
from collections.abc import Callable

from mjx_flipper.training import flags
from mjx_flipper.io import errors

# Flags this command sets itself: the program must be MJX-Warp's, one tick, into its own dir.
_OWN = ("--backend", "--physics-impl", "--steps", "--episodes", "--out", "--resume",
        "--heldout-every", "--devices", "--coordinator", "--num-processes", "--process-id")


class Prebuilder:
  """Compiles, for each CUDA architecture in `archs`, every Warp module a launch uses, at the
  block size that launch would have on a GPU, on `workers` threads (default: all cores; Warp
  runs NVRTC outside its codegen lock, as its own parallel `force_load` does). After
  `finish()`, `built` / `cached`: (module id, block size) pairs compiled now / found in the
  cache; `failed`: (module name, error) pairs."""

  def __init__(self, archs: tuple[int, ...], workers: int | None = None):
    import warp
    from warp._src import context

    self.archs, self._warp = archs, warp
    self._cuda_block_dim = lambda requested: context._resolve_launch_block_dim(  # noqa: SLF001
        types.SimpleNamespace(is_cpu=False), requested)  # Warp's own rule for a GPU launch.
    self._launch_signature = inspect.signature(warp.launch)
    self._pool = concurrent.futures.ThreadPoolExecutor(workers or os.cpu_count() or 1)
    self._jobs, self._seen, self._first, self._last = [], set(), None, None
    self.built, self.cached, self.failed = [], [], []

  def module(self, module, block_dim: int | None = None) -> None:
    """Queues `module` (a warp Module, with the kernels it has now: its hash names the
    binaries) for a build at a GPU launch's `block_dim`."""
    block_dim = self._cuda_block_dim(block_dim)
    key = (module.get_module_identifier(block_dim), block_dim)
    if key in self._seen:
      return
    self._seen.add(key)
    options = module.resolve_options(self._warp.config, block_dim=block_dim)
    self._first = self._first or time.perf_counter()
    self._jobs.append((key, module.name, self._pool.submit(self._build, module, options)))

  def _build(self, module, options) -> bool:
    compiled = any([module._compile(None, output_arch=arch, use_ptx=ptx, options=options)  # noqa: SLF001
                    for arch in self.archs for ptx in (False, True)])
    self._last = max(self._last or 0.0, time.perf_counter())
    return compiled

  def finish(self) -> float:
    """Waits for every queued build; returns the seconds from the first one's start to the
    last one's end."""
    for key, name, job in self._jobs:
      try:
        (self.built if job.result() else self.cached).append(key)
      except Exception as e:  # noqa: BLE001  That module is built on the GPU as ever.
        self.failed.append((name, f"{type(e).__name__}: {e}"))
    self._jobs = []
    self._pool.shutdown()
    return self._last - self._first if self._last else 0.0

  @contextlib.contextmanager
  def launches(self):
    """Within it, every `warp.launch` / `warp.launch_tiled` first queues its module, and so
    does `warp.get_suggested_block_size`: on a GPU that occupancy query loads the module at
    the module's own block size, which need not be the launch's (MuJoCo Warp's broadphase asks
    at 256, then launches at 128; on an H200 it was the one module a prebuilt run built)."""
    warp = self._warp
    launch, launch_tiled = warp.launch, warp.launch_tiled
    suggested_block_size = warp.get_suggested_block_size

    def recorded_launch(*args, **kwargs):
      bound = self._launch_signature.bind(*args, **kwargs).arguments
      self.module(bound["kernel"].module, bound.get("block_dim"))
      return launch(*args, **kwargs)

    def recorded_launch_tiled(*args, **kwargs):
      kernel = kwargs.get("kernel", args[0] if args else None)
      self.module(kernel.module, kwargs.get("block_dim"))
      return launch_tiled(*args, **kwargs)

    def recorded_suggested_block_size(kernel, *args, **kwargs):
      self.module(kernel.module, kernel.module.options["block_dim"])
      return suggested_block_size(kernel, *args, **kwargs)

    warp.launch, warp.launch_tiled = recorded_launch, recorded_launch_tiled
    warp.get_suggested_block_size = recorded_suggested_block_size
    try:
      yield self
    finally:
      warp.launch, warp.launch_tiled = launch, launch_tiled
      warp.get_suggested_block_size = suggested_block_size


def parse_archs(text: str) -> tuple[int, ...]:
  """argparse type: CUDA architectures, e.g. `90` or `80,90` (sm_80: A100, sm_90: H100/H200)."""
  bad = argparse.ArgumentTypeError(f"expected CUDA architectures like 90 or 80,90, got {text!r}")
  try:
    archs = tuple(int(a.strip().lower().removeprefix("sm_").replace(".", ""))
                  for a in text.split(","))
  except ValueError:
    raise bad from None
  if any(a < 50 or a > 200 for a in archs):
    raise bad
  return archs


@errors.one_line
def main(argv=None) -> int:
  argv = list(sys.argv[1:] if argv is None else argv)
  p = flags.Parser(prog="python -m mjx_flipper.prebuild", description=__doc__.splitlines()[0],
                 epilog="Any other flag is train's (python -m mjx_flipper.train --help): give "
                 "those of the run to come, e.g. --terrain mix --state-spec tuned.")
  p.add_argument("--arch", type=parse_archs, required=True,
                 help="CUDA architectures to build for, e.g. 90 (H100, H200) or 80,90")
  args, train_argv = p.parse_known_args(argv)
  for flag in train_argv:
    if flag.split("=")[0] in _OWN:
      p.error(f"{flag.split('=')[0]} is set by prebuild (one MJX-Warp tick in a temporary dir)")
  from mjx_flipper import train
  # Two worlds unless told: MuJoCo Warp's kernels do not depend on the count (2 and 8 worlds
  # built the same modules).
  train_argv = ["--num-envs", "2", *train_argv, "--backend", "mjx", "--physics-impl", "warp",
                "--steps", "1", "--heldout-every", "0", "--no-progress"]
  train.parser().parse_args(train_argv)  # A bad train flag: its one line, before any build.
  with tempfile.TemporaryDirectory(prefix="mjx_flipper_prebuild_") as tmp:
    return prebuild_program(args.arch, lambda: train.main([*train_argv, "--out", f"{tmp}/run"]),
                            p.error, "the training tick")


def prebuild_program(archs: tuple[int, ...], program: Callable[[], int | None],
                     error: Callable[[str], None], what: str) -> int:
  """Runs `program` (MJX-Warp, on Warp's CPU device) and builds, for each CUDA architecture in
  `archs`, every Warp module it launches, into the per-user cache; prints what it built.
  `error(message)` reports an architecture this Warp cannot build (and exits); `what` names
  the program in messages. Returns the program's exit code (0 once built)."""
  import jax

  from mjx_flipper.io import cache
  from mjx_flipper.physics import mjx_worlds
  # Warp follows JAX's device: its CPU, never a GPU. JAX has been imported by now and read
  # JAX_PLATFORMS then, so setting that variable here would change nothing (a user's
  # JAX_PLATFORMS=cuda stood); its config, read when the first backend starts, does.
  jax.config.update("jax_platforms", "cpu")
  cache.enable_warp_cache()  # Before Warp initialises.
  import warp
  warp.init()
  supported = set(warp._src.context.runtime.nvrtc_supported_archs)  # noqa: SLF001
  if not set(archs) <= supported:
    names = lambda archs: ", ".join(f"sm_{a}" for a in sorted(archs))
    error(f"this Warp's NVRTC cannot build {names(set(archs) - supported)}; it builds "
          f"{names(supported)}")

  prebuilder = Prebuilder(archs)
  from mujoco.mjx import warp as _  # noqa: F401  The modules a GPU run preloads.
  for name in mjx_worlds.STEP_MODULES:  # As they are when a GPU run preloads them.
    prebuilder.module(warp.get_module(name))
  with prebuilder.launches():
    rc = program() or 0
  seconds = prebuilder.finish()
  if rc:
    return rc
  for name, message in prebuilder.failed:
    print(f"warning: {name} not prebuilt ({message}); a GPU builds it on first use",
          file=sys.stderr)
  if not prebuilder.built and not prebuilder.cached:
    raise errors.InputError(f"{what} launched no Warp kernel; nothing was prebuilt")
  print(f"prebuilt {len(prebuilder.built)} Warp kernel modules for "
        f"{', '.join(f'sm_{a}' for a in archs)} in {seconds:.0f} s ({len(prebuilder.cached)} "
        f"were cached already) into {warp.config.kernel_cache_dir}")
  return 0


if __name__ == "__main__":
  sys.exit(main())
