"""Envs split over devices (`Shard`) and several processes (hosts) training together:
barriers and host-side gathers."""

from __future__ import annotations

from typing import NamedTuple

import jax
import numpy as np

_BARRIERS = [0]


class Shard(NamedTuple):
  """Where this tick's envs sit when the batch is split over devices (`jax.shard_map`).

  Every device holds the whole Q-table, RNG key and counters, and its own block of envs. The
  Q-update exchanges each env's (state, action, TD error, mask): an all-gather of a few bytes
  per env, never the table; every replica applies the same global update, so they stay equal.
  Random draws are made for all envs and sliced, so a sharded run equals an unsharded one.
  """

  axis: str | None = None  # Mesh axis of the envs; None: not sharded.

  def gather(self, x):
    return x if self.axis is None else jax.lax.all_gather(x, self.axis, tiled=True)

  def total(self, x):
    return x if self.axis is None else jax.lax.psum(x, self.axis)

  def local(self, x, n_local: int):
    if self.axis is None:
      return x
    start = jax.lax.axis_index(self.axis) * n_local
    return jax.lax.dynamic_slice_in_dim(x, start, n_local, axis=0)

  def n_global(self, n_local: int) -> int:
    return n_local if self.axis is None else n_local * jax.lax.axis_size(self.axis)


def barrier(name: str) -> None:
  """Waits for every process (a no-op with one). gloo gives a collective 30 s for all
  processes to arrive, so each host-side collective and the first (compiling) chunk are
  preceded by this barrier, which waits as long as needed."""
  if jax.process_count() == 1:
    return
  from jax._src import distributed
  _BARRIERS[0] += 1
  distributed.global_state.client.wait_at_barrier(f"{name}-{_BARRIERS[0]}", 3_600_000)


def to_host(x) -> np.ndarray:
  """A host copy of `x`; env-sharded leaves spread over several hosts are gathered first."""
  if isinstance(x, jax.Array) and not x.is_fully_addressable:
    if x.is_fully_replicated:
      return np.asarray(x.addressable_data(0))
    from jax.experimental import multihost_utils
    barrier("gather")
    return np.asarray(multihost_utils.process_allgather(x, tiled=True))
  return np.asarray(x)


def gather_episodes(episodes):
  """Every process's rows of a chunk's episode records (all processes call it)."""
  if jax.process_count() == 1:
    return episodes
  from jax.experimental import multihost_utils
  barrier("episodes")
  return multihost_utils.process_allgather(episodes, tiled=True)
