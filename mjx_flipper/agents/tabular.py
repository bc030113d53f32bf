"""The paper's agent: tabular Q-learning with Boltzmann action selection (eqs. 1-2, 7), and
expected SARSA on the same table; both behind the agent protocol (`mjx_flipper.agents`).

Batched over envs: `learn` applies one tick's TD updates as a single scatter, `act` picks
each deciding env's next action (eq. 7's transfer is `train_tick.transfer`). The state
index comes from a `spec.StateSpec`; the task that produces transitions is `mjx_flipper.core.task`.
Defaults are the paper's; the schedule fields (`*_end`, `anneal_episodes`, `epsilon`,
`duplicates`) are the variants `experiments/learning_study.py` compares.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mjx_flipper.core import distributed

DUPLICATES = ("mean", "sequential")


@dataclasses.dataclass(frozen=True)
class QConfig:
  alpha: float = 0.1
  gamma: float = 0.9
  temperature: float = 0.2
  # Linear schedules over completed episodes, from the value above to `*_end` at
  # `anneal_episodes` (0: constant, the paper).
  temperature_end: float | None = None
  alpha_end: float | None = None
  anneal_episodes: int = 0
  epsilon: float = 0.0  # Share of decisions taken uniformly at random (an exploration floor).
  # An exploration bonus c / sqrt(1 + N(s, a)) added to Q in eq. 2's draw only (never to the
  # learned Q or a greedy choice); N counts the transitions learned from (s, a). c = 1 is the
  # Q-gap (one -10 penalty at alpha 0.1) at which a table locks in at the paper's T.
  count_bonus: float = 0.0
  # Envs that share (s, a) in one tick: "mean" moves Q as one transition would; "sequential"
  # as that many transitions applied one after another would (1 - (1 - alpha)^count).
  duplicates: str = "mean"

  def describe(self) -> str:
    """One line for logs, e.g. "alpha 0.1, T 1.0 -> 0.05 over 200 episodes"."""
    return (f"alpha {self.alpha}" + (f" -> {self.alpha_end}" if self.alpha_end else "")
            + f", T {self.temperature}"
            + (f" -> {self.temperature_end}" if self.temperature_end else "")
            + (f" over {self.anneal_episodes} episodes" if self.anneal_episodes else "")
            + (f", epsilon {self.epsilon}" if self.epsilon else "")
            + (f", count bonus {self.count_bonus}" if self.count_bonus else "")
            + (f", {self.duplicates} duplicates" if self.duplicates != "mean" else ""))

  def annealed(self, start: float, end: float | None, episodes):
    if end is None or self.anneal_episodes <= 0:
      return start
    f = jnp.clip(episodes / self.anneal_episodes, 0.0, 1.0)
    return start + f * (end - start)


# Named agents (`train --agent`). `tuned`, the deploy preset: the paper's alpha 0.1 at T 1.0,
# the temperature the exploration study chose on the validation stream (experiments/
# RESULTS.md, "Exploration"; 10 seeds each of T 0.2, 1.0, 2.0 on one H200): at the paper's
# T 0.2 a Q-gap of 1-2 between poses makes eq. 2 all but greedy after the first penalties,
# and a table locks in the first pose that paid (ledges 0 of 10 on 9 seeds in 10). `anneal`:
# a hot start T 1.0 cooled to near-greedy T 0.05 over the first 200 episodes (the physics v2
# study's best).
PRESETS = {
    "paper": QConfig(),
    "tuned": QConfig(temperature=1.0),
    "anneal": QConfig(temperature=1.0, temperature_end=0.05, anneal_episodes=200),
}


class AgentState(NamedTuple):
  """What the agent carries between ticks."""

  q: jax.Array  # (n_states, n_actions) float32
  # (n_states, n_actions) float32 transitions learned from each (s, a); None (no leaf, so the
  # checkpoint keeps the table alone) unless a count bonus needs it.
  counts: jax.Array | None = None


def init(n_states: int, n_actions: int, counts: bool = False) -> AgentState:
  zeros = lambda: jnp.zeros((n_states, n_actions), jnp.float32)
  return AgentState(zeros(), zeros() if counts else None)


def boltzmann_probs(q_row, temperature: float):
  """Eq. 2: P(a|s) = exp(Q(s,a)/T) / sum_b exp(Q(s,b)/T); q_row (..., n_actions)."""
  return jax.nn.softmax(q_row / temperature, axis=-1)


def select_actions(key, q_rows, temperature: float):
  """One Boltzmann sample per row of q_rows (n, n_actions) -> (n,) int32."""
  return actions_from_noise(q_rows, temperature, jax.random.gumbel(key, q_rows.shape))


def actions_from_noise(q_rows, temperature, gumbel):
  """Eq. 2 by the Gumbel-max trick: argmax(Q/T + g), g ~ Gumbel(0, 1), same shape as q_rows.
  Taking the noise as an argument lets a sharded batch slice one global draw."""
  return jnp.argmax(q_rows / temperature + gumbel, axis=-1).astype(jnp.int32)


def td_errors(q, s, a, r, s_next, terminal, gamma: float, next_probs=None):
  """delta = r + gamma * V(s') * (1 - terminal) - Q(s, a), all (n,): V(s') = max_b Q(s', b)
  (Q-learning), or sum_b pi(b|s') Q(s', b) where `next_probs` (n, n_actions) gives pi
  (expected SARSA)."""
  rows = q[s_next]
  value = jnp.max(rows, axis=-1) if next_probs is None else jnp.sum(next_probs * rows, -1)
  bootstrap = jnp.where(terminal, 0.0, value)
  return r + gamma * bootstrap - q[s, a]


def current_temperature(cfg: QConfig, episodes, temperature_scale=None):
  """Eq. 2's T now: the annealed schedule, times each env's `temperature_scale` (n,) where a
  population gives its members their own T; a scalar or (n, 1)."""
  temperature = cfg.annealed(cfg.temperature, cfg.temperature_end, episodes)
  return temperature if temperature_scale is None else temperature * temperature_scale[:, None]


def behaviour_probs(cfg: QConfig, q_rows, episodes, temperature_scale=None):
  """pi(a|s) (n, n_actions) of the exploring agent (`act`): eq. 2 at the current T, mixed
  with the uniform choice of the epsilon floor."""
  p = boltzmann_probs(q_rows, current_temperature(cfg, episodes, temperature_scale))
  return (1.0 - cfg.epsilon) * p + cfg.epsilon / q_rows.shape[-1]


def _flat(q, s, a, mask):
  """(n,) each masked env's flat (s, a) index into q; unmasked ones out of range (dropped)."""
  n_states, n_actions = q.shape
  return jnp.where(mask, s * n_actions + a, n_states * n_actions)


def count_visits(counts, s, a, mask):
  """`counts` (n_states, n_actions) plus one for each masked env's (s, a), each (n,)."""
  return counts.reshape(-1).at[_flat(counts, s, a, mask)].add(1.0, mode="drop").reshape(
      counts.shape)


def apply_updates(q, s, a, delta, mask, alpha, duplicates: str = "mean"):
  """Q(s,a) += alpha' * mean(delta) over the masked envs that share (s, a).

  With `duplicates="mean"` alpha' = alpha: a batch of n identical transitions moves Q as far
  as one transition would (not n times as far); with "sequential" alpha' = 1 - (1 - alpha)^n,
  as far as n of them applied one after another. Either way the result does not depend on
  the order of envs, and unmasked envs change nothing.

  Args:
    q: table (n_states, n_actions); donate it to update in place.
    s, a: (n,) int32 state and action of each env's transition.
    delta: (n,) TD errors computed from the table before this update.
    mask: (n,) bool, which envs learn from their transition this step.
  """
  n_states, n_actions = q.shape
  flat = _flat(q, s, a, mask)
  _, inverse, counts = jnp.unique(flat, return_inverse=True, return_counts=True,
                                  size=flat.shape[0], fill_value=n_states * n_actions)
  count = counts[inverse.reshape(flat.shape)]
  rate = alpha if duplicates == "mean" else 1.0 - (1.0 - alpha) ** count
  step = jnp.where(mask, rate * delta / count, 0.0)
  return q.reshape(-1).at[flat].add(step.astype(q.dtype), mode="drop").reshape(q.shape)


def learn(cfg: QConfig, q, s, a, r, s_next, terminal, mask, episodes,
          shard: distributed.Shard = distributed.Shard(), expected: bool = False,
          temperature_scale=None):
  """The table after one tick's transitions (each (n,) on this shard), eq. 1 batched
  (`expected`: expected SARSA's target instead of the max, at each env's T).

  `episodes`: completed episodes so far (drives the alpha schedule)."""
  probs = (behaviour_probs(cfg, q[s_next], episodes, temperature_scale) if expected
           else None)
  delta = td_errors(q, s, a, r, s_next, terminal, cfg.gamma, probs)
  g = shard.gather
  alpha = cfg.annealed(cfg.alpha, cfg.alpha_end, episodes)
  return apply_updates(q, g(s), g(a), g(delta), g(mask), alpha, cfg.duplicates)


def act(cfg: QConfig, q, s, key, episodes, greedy: bool = False,
        shard: distributed.Shard = distributed.Shard(), temperature_scale=None, counts=None):
  """Each env's action (n,) int32 in state `s` (n,): eq. 2 (or the highest Q if `greedy`),
  each env's T scaled by `temperature_scale` (n,) if given, on Q plus the count bonus where
  `counts` (n_states, n_actions) are given.

  Noise is drawn for all envs and sliced to this block (see `distributed.Shard`)."""
  rows = q[s]
  if greedy:
    return jnp.argmax(rows, axis=-1).astype(jnp.int32)
  if counts is not None:
    rows = rows + cfg.count_bonus / jnp.sqrt(1.0 + counts[s])
  n, n_actions = rows.shape
  n_all = shard.n_global(n)
  gumbel = shard.local(jax.random.gumbel(key, (n_all, n_actions)), n)
  actions = actions_from_noise(rows, current_temperature(cfg, episodes, temperature_scale),
                               gumbel)
  if cfg.epsilon > 0:
    k_coin, k_any = jax.random.split(jax.random.fold_in(key, 1))
    coin = shard.local(jax.random.uniform(k_coin, (n_all,)), n)
    anything = shard.local(jax.random.randint(k_any, (n_all,), 0, n_actions), n)
    actions = jnp.where(coin < cfg.epsilon, anything.astype(jnp.int32), actions)
  return actions


@dataclasses.dataclass(frozen=True)
class QLearning:
  """The paper's agent behind the agent protocol (`mjx_flipper.agents`): a table of Q over
  the state index, learned by eq. 1, acting by eq. 2."""

  config: QConfig = QConfig()
  name = "q-learning"  # Class attributes, not fields: the registry's key.
  expected = False

  def init(self, key, n_states: int, n_actions: int) -> AgentState:
    del key  # A zero table; the exploration noise comes with each `act`.
    return init(n_states, n_actions, counts=self.config.count_bonus > 0)

  def act(self, state: AgentState, obs, key, episodes, greedy: bool = False,
          shard: distributed.Shard = distributed.Shard(), temperature_scale=None):
    return act(self.config, state.q, obs.index, key, episodes, greedy, shard,
               temperature_scale, state.counts)

  def learn(self, state: AgentState, s, a, tr, episodes,
            shard: distributed.Shard = distributed.Shard(),
            temperature_scale=None) -> AgentState:
    q = learn(self.config, state.q, s, a, tr.reward, tr.obs.index, tr.terminal, tr.learn,
              episodes, shard, self.expected, temperature_scale)
    if state.counts is None:
      return AgentState(q)
    g = shard.gather
    return AgentState(q, count_visits(state.counts, g(s), g(a), g(tr.learn)))

  def table(self, state: AgentState):
    return state.q

  def with_table(self, state: AgentState, q) -> AgentState:
    return state._replace(q=q)


@dataclasses.dataclass(frozen=True)
class ExpectedSarsa(QLearning):
  """Expected SARSA (van Seijen et al. 2009) on the same table: the TD target's bootstrap is
  the mean of Q(s', .) under the exploring policy itself (eq. 2 at the current T, with the
  epsilon floor), which learns the value of the exploring robot rather than of a greedy one,
  with less variance than SARSA's sampled next action."""

  name = "expected-sarsa"
  expected = True
