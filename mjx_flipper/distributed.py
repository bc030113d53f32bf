"""Several processes (hosts) training together: barriers and host-side gathers."""

from __future__ import annotations

import jax
import numpy as np

_BARRIERS = [0]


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
