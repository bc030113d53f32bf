"""Which physics steps the worlds: the `mjx` backend (MJX-Warp or MJX-JAX) or `cpu` (C MuJoCo)."""

from __future__ import annotations

import jax
from mjx_flipper.io import errors


def pick_backend(name: str) -> str:
  """`auto` -> `mjx` where JAX sees an accelerator, else `cpu`."""
  if name != "auto":
    return name
  return "mjx" if jax.default_backend() in ("gpu", "cuda", "rocm", "tpu") else "cpu"


def pick_impl(backend: str, impl: str | None) -> str | None:
  """The MJX implementation a run uses (None for the cpu backend)."""
  if backend != "mjx":
    return None
  from mjx_flipper.physics import mjx_worlds
  return mjx_worlds.default_impl() if impl in (None, "auto") else impl


def make_backend(cfg, backend: str, num_envs: int, threads=None, devices=None, impl=None,
                 graph_mode: str | None = None, agent=None):
  """The backend object (`run`, `init`, `restore`, `physics_state`) that trains `agent`
  (default: the paper's); `errors.InputError` on bad sizes."""
  if backend == "mjx":
    from mjx_flipper.training import mjx_backend
    try:
      return mjx_backend.MjxBackend(cfg, num_envs, devices, pick_impl(backend, impl),
                                    graph_mode, agent)
    except ValueError as e:
      raise errors.InputError(str(e)) from None
  from mjx_flipper.training import cpu_backend
  return cpu_backend.CpuBackend(cfg, num_envs, threads, agent)
