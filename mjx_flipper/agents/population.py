"""A population of K table agents trained side by side in one run (`train --population K`).

The worlds are split into K contiguous shares (world i of n belongs to member i * K // n);
each member learns only from its own share's transitions and acts there by its own table.
The K tables are one table of K * n_states rows: member k's state s is row k * n_states + s,
so the inner agent's single masked scatter updates every member in the same tick, and a
member never sees another's transitions. Members differ by their worlds and their noise (one
seed each would add nothing the split does not) and, if `temperatures` is given, by their
Boltzmann temperature (eq. 2's T; an annealed T keeps its schedule, scaled to the member's
start). Each member's schedules (annealed T, alpha) run on its own share of the episodes.
The temperatures are part of the state, not of the compiled tick: runs that differ only by
them share one compilation.

The run scores every member on the validation stream (`heldout.VALIDATION_STREAM`) and
deploys the best; with population-based training (`exploit`) the worst quarter then restart
from a copy of the best member's table at a perturbed T. `table` is the deployed member's, so
export, eval, drive and the Gym env run it without knowing there was a population. `deployed` is part of the state, so a resumed
run deploys what the uninterrupted one would.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjx_flipper.core import distributed


class PopulationState(NamedTuple):
  members: object  # the inner agent's state over size * n_states rows
  deployed: jax.Array  # int32 scalar: the member `table` exports
  temperature_scale: jax.Array  # (size,) float32: member T / the inner agent's T


@dataclasses.dataclass(frozen=True)
class Population:
  """`size` copies of a table agent (`inner`, e.g. `tabular.QLearning`) behind the agent
  protocol (`mjx_flipper.agents`)."""

  inner: object
  size: int
  temperatures: tuple[float, ...] | None = None  # (size,) each member's T; None: the inner's

  def __post_init__(self):
    if self.temperatures is not None and (
        len(self.temperatures) != self.size
        or not all(0.0 < t < float("inf") for t in self.temperatures)):
      raise ValueError(f"a population of {self.size} needs {self.size} positive temperatures, "
                       f"got {list(self.temperatures)}")

  @property
  def name(self) -> str:
    return self.inner.name

  @property
  def config(self):
    return self.inner.config

  def init(self, key, n_states: int, n_actions: int) -> PopulationState:
    own = self.temperatures or (self.inner.config.temperature,) * self.size
    scale = jnp.asarray(own, jnp.float32) / self.inner.config.temperature
    return PopulationState(self.inner.init(key, self.size * n_states, n_actions),
                           jnp.zeros((), jnp.int32), scale)

  def member_of(self, n_local: int, shard: distributed.Shard = distributed.Shard()):
    """(n_local,) int32: the member each of this shard's worlds belongs to."""
    n = shard.n_global(n_local)
    return shard.local(jnp.arange(n, dtype=jnp.int32) * self.size // n, n_local)

  def _rows(self, state: PopulationState, index, shard):
    n_states = self.inner.table(state.members).shape[0] // self.size
    return self.member_of(index.shape[0], shard) * n_states + index

  def _scale(self, state: PopulationState, n_local: int, shard):
    return state.temperature_scale[self.member_of(n_local, shard)]

  def act(self, state: PopulationState, obs, key, episodes, greedy: bool = False,
          shard: distributed.Shard = distributed.Shard()):
    n = obs.index.shape[0]
    obs = obs._replace(index=self._rows(state, obs.index, shard))
    return self.inner.act(state.members, obs, key, episodes // self.size, greedy, shard,
                          temperature_scale=self._scale(state, n, shard))

  def learn(self, state: PopulationState, s, a, tr, episodes,
            shard: distributed.Shard = distributed.Shard()) -> PopulationState:
    n = s.shape[0]
    tr = tr._replace(obs=tr.obs._replace(index=self._rows(state, tr.obs.index, shard)))
    members = self.inner.learn(state.members, self._rows(state, s, shard), a, tr,
                               episodes // self.size, shard,
                               temperature_scale=self._scale(state, n, shard))
    return state._replace(members=members)

  def member_temperatures(self, state: PopulationState) -> list[float]:
    """Each member's starting T (eq. 2), as config.json and validation.csv record it."""
    scale = [float(x) for x in jax.device_get(state.temperature_scale)]
    return [self.inner.config.temperature * x for x in scale]

  def tables(self, state: PopulationState):
    """(size, n_states, n_actions): every member's table."""
    q = self.inner.table(state.members)
    return q.reshape(self.size, q.shape[0] // self.size, q.shape[1])

  def table(self, state: PopulationState):
    return self.tables(state)[state.deployed]

  def with_table(self, state: PopulationState, q) -> PopulationState:
    """Every member starts from `q` (a transfer start); the deployed one then runs `q`."""
    tiled = jnp.tile(jnp.asarray(q), (self.size, 1))
    return state._replace(members=self.inner.with_table(state.members, tiled))

  def with_tables(self, state: PopulationState, tables) -> PopulationState:
    """`state` with the members' tables (size, n_states, n_actions) set."""
    tables = jnp.asarray(tables)
    return state._replace(members=self.inner.with_table(
        state.members, tables.reshape(-1, tables.shape[-1])))

  def with_deployed(self, state: PopulationState, member: int) -> PopulationState:
    return state._replace(deployed=jnp.asarray(member, jnp.int32))

  def worst(self, shares) -> list[int]:
    """The members `exploit` restarts: the worst quarter by `shares` (at least one; ties:
    the higher member counts as worse), worst first."""
    order = sorted(range(self.size), key=lambda k: (float(shares[k]), -k))
    return order[:max(1, self.size // 4)]

  def exploit(self, state: PopulationState, shares) -> PopulationState:
    """Population-based training's step (Jaderberg et al. 2017) after a validation: the
    worst quarter of the members (`worst`; `shares` (size,) their validation success) take a
    copy of the best member's table (and its visit counts, under a count bonus) and its T times
    0.8 or 1.25 (alternately, so the copies explore both ways). Deterministic: a resume redoes
    exactly this."""
    best, worst = int(np.argmax(shares)), self.worst(shares)
    tables = np.array(self.tables(state))
    scale = np.array(state.temperature_scale)
    for i, k in enumerate(worst):
      tables[k] = tables[best]
      scale[k] = scale[best] * (0.8 if i % 2 == 0 else 1.25)
    state = self.with_tables(state, tables)
    counts = getattr(state.members, "counts", None)
    if counts is not None:  # A copied table brings its visits: its count bonus is the best's.
      c = np.array(counts).reshape(self.size, -1, counts.shape[-1])
      for k in worst:
        c[k] = c[best]
      state = state._replace(members=state.members._replace(
          counts=jnp.asarray(c.reshape(counts.shape), counts.dtype)))
    return state._replace(temperature_scale=jnp.asarray(scale, jnp.float32))
