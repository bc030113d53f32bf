"""The host loop of training, apart from any CLI: advance a backend's carry by chunks of
control ticks (one jitted scan on MJX) until a number of episodes or ticks, handing each
chunk's finished episodes to a callback (logs, probes, checkpoints).

  carry = backend.init(jax.random.PRNGKey(0))
  carry, progress = trainer.fit(backend, carry, episodes=1000, on_chunk=log)
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from mjx_flipper.core import distributed

CHUNK_TICKS = 50  # Control ticks per host-loop iteration (5 s of simulated time).


class Progress(NamedTuple):
  """Where a `fit` call stands after a chunk."""

  episodes: int  # completed episodes of the run (the carry's count)
  ticks: int  # control ticks of the run
  run_ticks: int  # control ticks this call stepped
  wall_s: float  # since this call started


def fit(backend, carry, episodes: int | None = None, steps: int | None = None,
        on_chunk: Callable | None = None, stop: Callable[[], bool] = lambda: False,
        chunk: int = CHUNK_TICKS):
  """Trains until the run has `episodes` completed episodes or, if `steps` is given, that
  many control ticks (a chunk may finish a few episodes past the target), or until `stop()`.

  Args:
    backend: a `backends` backend (`run(carry, n) -> (carry, episodes)`).
    carry: its carry (`backend.init` or `backend.restore`).
    on_chunk: called after every chunk as on_chunk(carry, episodes, progress), `episodes` the
      chunk's `task.Episodes` on the host (ticks, envs), gathered over processes; a carry it
      returns replaces the one training goes on with (a population's deployed member).
  Returns (carry, progress).
  """
  import jax
  if (episodes is None) == (steps is None):
    raise ValueError("fit needs exactly one of episodes and steps")
  start = time.perf_counter()
  done, run_ticks = int(carry.train.counters.episodes), 0
  while True:
    ticks = int(carry.train.counters.ticks)
    if (steps and ticks >= steps) or (not steps and done >= episodes) or stop():
      break
    n = chunk if not steps else min(chunk, steps - ticks)
    if jax.process_count() > 1:
      backend.compile(carry, n)  # Into the persistent cache, then all start together.
      distributed.barrier("chunk")
    carry, eps = backend.run(carry, n)
    run_ticks += n
    # Each process holds its envs' rows: gather them, then to the host.
    eps = jax.device_get(distributed.gather_episodes(eps))
    done += int(np.sum(eps.done))
    if on_chunk is not None:
      new = on_chunk(carry, eps, Progress(done, ticks + n, run_ticks, time.perf_counter() - start))
      carry = carry if new is None else new
  return carry, Progress(done, int(carry.train.counters.ticks), run_ticks,
                         time.perf_counter() - start)
