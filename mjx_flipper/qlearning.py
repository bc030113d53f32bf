"""Tabular Q-learning with Boltzmann action selection (eqs. 1-2), batched over envs."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class QConfig:
  alpha: float = 0.1
  gamma: float = 0.9
  temperature: float = 0.2


def boltzmann_probs(q_row, temperature: float):
  """Eq. 2: P(a|s) = exp(Q(s,a)/T) / sum_b exp(Q(s,b)/T); q_row (..., n_actions)."""
  return jax.nn.softmax(q_row / temperature, axis=-1)


def select_actions(key, q_rows, temperature: float):
  """One Boltzmann sample per row of q_rows (n, n_actions) -> (n,) int32."""
  return actions_from_noise(q_rows, temperature, jax.random.gumbel(key, q_rows.shape))


def actions_from_noise(q_rows, temperature: float, gumbel):
  """Eq. 2 by the Gumbel-max trick: argmax(Q/T + g), g ~ Gumbel(0, 1), same shape as q_rows.
  Taking the noise as an argument lets a sharded batch slice one global draw."""
  return jnp.argmax(q_rows / temperature + gumbel, axis=-1).astype(jnp.int32)


def td_errors(q, s, a, r, s_next, terminal, gamma: float):
  """delta = r + gamma * max_b Q(s', b) * (1 - terminal) - Q(s, a), all (n,)."""
  bootstrap = jnp.where(terminal, 0.0, jnp.max(q[s_next], axis=-1))
  return r + gamma * bootstrap - q[s, a]


def apply_updates(q, s, a, delta, mask, alpha: float):
  """Q(s,a) += alpha * mean(delta) over the masked envs that share (s, a).

  Envs hitting the same (state, action) in one batch step are averaged, so a batch of n
  identical transitions moves Q as far as one transition would (not n times as far), and the
  result does not depend on the order of envs. Unmasked envs change nothing.

  Args:
    q: table (n_states, n_actions); donate it to update in place.
    s, a: (n,) int32 state and action of each env's transition.
    delta: (n,) TD errors computed from the table before this update.
    mask: (n,) bool, which envs learn from their transition this step.
  """
  n_states, n_actions = q.shape
  flat = jnp.where(mask, s * n_actions + a, n_states * n_actions)  # Out of range: dropped.
  _, inverse, counts = jnp.unique(flat, return_inverse=True, return_counts=True,
                                  size=flat.shape[0], fill_value=n_states * n_actions)
  step = jnp.where(mask, alpha * delta / counts[inverse.reshape(flat.shape)], 0.0)
  return q.reshape(-1).at[flat].add(step.astype(q.dtype), mode="drop").reshape(q.shape)
