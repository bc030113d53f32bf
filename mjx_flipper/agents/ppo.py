"""Proximal policy optimization (Schulman et al. 2017) behind the agent protocol: a categorical
policy over the same 25 (front, rear) flipper targets as the table, on the observation's
continuous features instead of its state index.

Decisions come per env at the task's own events (`task.tick`: every `decision_distance` of
travel, a timeout, a tip-over), not at every tick, so the rollout is a per-env buffer
(n, horizon) that each env fills at its own pace with the transitions it closes; an update
runs when one env's row is full. Its advantages are GAE(lambda) along each env's row with the
paper's per-decision discount (gamma 0.9), cut at episode ends and bootstrapped where the time
limit truncated. The features are normalized with running statistics, updated after each
update (so the update's first ratios are exactly 1).

Why not Brax's PPO: it steps a Brax `Env` at a fixed rate and owns its training loop; this
task decides at events over per-world terrain, and a run must keep the project's resume,
checkpoints, probes and CPU backend. The loss and the buffer here are the textbook PPO-clip;
optax does the optimization. Single-device only (the buffer is per env).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mjx_flipper.agents.network import (N_FEATURES, N_FEATURES_NO_RATES, features, forward,
                                         normalized)
from mjx_flipper.core import distributed


@dataclasses.dataclass(frozen=True)
class PPOConfig:
  learning_rate: float = 3e-4
  gamma: float = 0.9  # Per decision, as the table's (the paper's).
  gae_lambda: float = 0.95
  clip: float = 0.2
  entropy_cost: float = 0.01
  value_cost: float = 0.5
  max_grad_norm: float = 0.5
  horizon: int = 16  # Decisions per env between updates.
  epochs: int = 4
  minibatches: int = 4
  hidden_size: int = 64
  hidden_layers: int = 2
  # The IMU gyro's roll and pitch rates as two more inputs. Off by default: on 5 seeds at the
  # CPU budget they did not help (experiments/RESULTS.md), and runs from before keep 19 inputs.
  gyro_inputs: bool = False

  @property
  def n_features(self) -> int:
    return N_FEATURES if self.gyro_inputs else N_FEATURES_NO_RATES

  def describe(self) -> str:
    return (f"PPO lr {self.learning_rate}, {self.hidden_layers}x{self.hidden_size} tanh, "
            f"horizon {self.horizon}, {self.epochs} epochs x {self.minibatches} minibatches"
            + (", gyro rates as inputs" if self.gyro_inputs else ""))


class Buffer(NamedTuple):
  """Each env's closed transitions since the last update (n, horizon, ...); `count` (n,)."""

  obs: jax.Array  # (n, H, F) features where the decision was taken
  next_obs: jax.Array  # (n, H, F) where it closed
  action: jax.Array  # (n, H) int32
  logp: jax.Array  # (n, H) log-probability of the action under the policy that took it
  reward: jax.Array
  terminal: jax.Array  # bool: no bootstrap (goal, tip-over)
  done: jax.Array  # bool: the episode ended here (terminal or time limit)
  count: jax.Array  # (n,) int32


class PPOState(NamedTuple):
  actor: list  # [(W, b), ...] -> 25 logits
  critic: list  # [(W, b), ...] -> 1 value
  opt: object  # optax state of (actor, critic)
  norm_count: jax.Array  # () float32: features seen by the normalizer
  norm_mean: jax.Array  # (F,)
  norm_m2: jax.Array  # (F,) sum of squared deviations
  pending_obs: jax.Array  # (n, F) each env's last decision's features
  pending_logits: jax.Array  # (n, 25) ... and the logits it acted on
  buffer: Buffer
  key: jax.Array  # Minibatch shuffles only, never the run's key.
  updates: jax.Array  # () int32


def _mlp(key, sizes, last_scale):
  layers = []
  keys = jax.random.split(key, len(sizes) - 1)
  for i, (k, a, b) in enumerate(zip(keys, sizes[:-1], sizes[1:])):
    # Orthogonal weights, the last layer small: the PPO implementation details' choice,
    # a near-uniform first policy.
    scale = last_scale if i == len(sizes) - 2 else np.sqrt(2.0)
    layers.append((jax.nn.initializers.orthogonal(scale)(k, (a, b), jnp.float32),
                   jnp.zeros((b,), jnp.float32)))
  return layers


@dataclasses.dataclass(frozen=True)
class PPO:
  """PPO-clip behind the agent protocol (`mjx_flipper.agents`); `policy` exports its actor."""

  config: PPOConfig = PPOConfig()
  name = "ppo"
  per_env_state = True  # `init` takes n_envs: the rollout buffer is per env.

  def _optimizer(self):
    c = self.config
    return optax.chain(optax.clip_by_global_norm(c.max_grad_norm), optax.adam(c.learning_rate))

  def init(self, key, n_states: int, n_actions: int, n_envs: int = 1) -> PPOState:
    del n_states
    c, k_a, k_c, k_s = self.config, *jax.random.split(key, 3)
    hidden = [c.hidden_size] * c.hidden_layers
    actor = _mlp(k_a, [c.n_features, *hidden, n_actions], 0.01)
    critic = _mlp(k_c, [c.n_features, *hidden, 1], 1.0)
    h, f = c.horizon, c.n_features
    zeros = lambda *s, t=jnp.float32: jnp.zeros(s, t)
    buffer = Buffer(zeros(n_envs, h, f), zeros(n_envs, h, f), zeros(n_envs, h, t=jnp.int32),
                    zeros(n_envs, h), zeros(n_envs, h), zeros(n_envs, h, t=bool),
                    zeros(n_envs, h, t=bool), zeros(n_envs, t=jnp.int32))
    return PPOState(actor, critic, self._optimizer().init((actor, critic)), zeros(),
                    zeros(f), zeros(f), zeros(n_envs, f), zeros(n_envs, n_actions), buffer, k_s,
                    jnp.zeros((), jnp.int32))

  def with_envs(self, state: PPOState, n_envs: int) -> PPOState:
    """`state`'s networks with empty per-env parts for `n_envs` envs (a probe's worlds)."""
    fresh = self.init(state.key, 0, state.pending_logits.shape[1], n_envs)
    return state._replace(pending_obs=fresh.pending_obs, pending_logits=fresh.pending_logits,
                          buffer=fresh.buffer)

  # -- the policy ----------------------------------------------------------------------------
  def _var(self, state: PPOState):
    return jnp.where(state.norm_count > 1, state.norm_m2 / jnp.maximum(state.norm_count, 1), 1.0)

  def _logits(self, state: PPOState, actor, x):
    return forward(actor, normalized(x, state.norm_mean, self._var(state)))

  def act(self, state: PPOState, obs, key, episodes, greedy: bool = False,
          shard: distributed.Shard = distributed.Shard()):
    del episodes
    logits = self._logits(state, state.actor, features(obs, width=self.config.n_features))
    if greedy:
      return jnp.argmax(logits, -1).astype(jnp.int32)
    n = logits.shape[0]  # Drawn for all envs and sliced, as the table's noise.
    keys = jax.random.split(key, shard.n_global(n))
    draw = jax.vmap(jax.random.categorical)(shard.local(keys, n), logits)
    return draw.astype(jnp.int32)

  policy_kind = "network"  # What `export` is (`mjx_flipper.evaluation.policy.KINDS`).

  def export(self, state: PPOState) -> dict[str, np.ndarray]:
    """The deployed policy's arrays: the actor's layers (w0, b0, ...) and the normalizer."""
    out = {"mean": np.asarray(state.norm_mean), "var": np.asarray(self._var(state))}
    for i, (w, b) in enumerate(state.actor):
      out[f"w{i}"], out[f"b{i}"] = np.asarray(w), np.asarray(b)
    return out

  # -- learning ------------------------------------------------------------------------------
  def learn(self, state: PPOState, s, a, tr, episodes,
            shard: distributed.Shard = distributed.Shard()) -> PPOState:
    del s, episodes
    b, h = state.buffer, self.config.horizon
    n = b.count.shape[0]
    rows = jnp.arange(n)
    x_next = features(tr.obs, width=self.config.n_features)
    write = tr.learn & (b.count < h)
    k = jnp.minimum(b.count, h - 1)

    def put(buf, value):
      keep = write.reshape((n,) + (1,) * (value.ndim - 1))
      return buf.at[rows, k].set(jnp.where(keep, value, buf[rows, k]))

    logp = jax.nn.log_softmax(state.pending_logits)[rows, a]
    b = Buffer(put(b.obs, state.pending_obs), put(b.next_obs, x_next), put(b.action, a),
               put(b.logp, logp), put(b.reward, tr.reward), put(b.terminal, tr.terminal),
               put(b.done, tr.done), b.count + write.astype(jnp.int32))
    state = state._replace(buffer=b)
    state = jax.lax.cond(jnp.max(b.count) >= h, self._update, lambda st: st, state)
    # The deciding envs act next on these features with these logits (`act`, same state).
    logits = self._logits(state, state.actor, x_next)
    d = tr.decide[:, None]
    return state._replace(pending_obs=jnp.where(d, x_next, state.pending_obs),
                          pending_logits=jnp.where(d, logits, state.pending_logits))

  def _advantages(self, state: PPOState):
    """(advantages, returns, valid), each (n, H): GAE(lambda) along each env's row."""
    c, b = self.config, state.buffer
    h = c.horizon
    valid = jnp.arange(h)[None] < b.count[:, None]
    var = self._var(state)
    value = lambda x: forward(state.critic, normalized(x, state.norm_mean, var))[..., 0]
    v, v_next = value(b.obs), value(b.next_obs)
    delta = b.reward + c.gamma * (1.0 - b.terminal) * v_next - v

    def back(carry, step):
      adv_next, valid_next = carry
      d, done, ok = step
      adv = jnp.where(ok, d + c.gamma * c.gae_lambda * (1.0 - done) * valid_next * adv_next, 0.0)
      return (adv, ok.astype(jnp.float32)), adv

    n = b.count.shape[0]
    _, adv = jax.lax.scan(back, (jnp.zeros(n), jnp.zeros(n)), (delta.T, b.done.T, valid.T),
                          reverse=True)
    adv = adv.T
    return adv, adv + v, valid

  def _loss(self, params, state: PPOState, batch):
    c = self.config
    actor, critic = params
    obs, action, old_logp, adv, ret, mask = batch
    x = normalized(obs, state.norm_mean, self._var(state))
    logp_all = jax.nn.log_softmax(forward(actor, x))
    logp = jnp.take_along_axis(logp_all, action[:, None], 1)[:, 0]
    ratio = jnp.exp(logp - old_logp)
    pg = -jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - c.clip, 1 + c.clip) * adv)
    v = forward(critic, x)[:, 0]
    entropy = -jnp.sum(jnp.exp(logp_all) * logp_all, -1)
    mean = lambda z: jnp.sum(z * mask) / jnp.maximum(jnp.sum(mask), 1.0)
    return mean(pg) + c.value_cost * mean(0.5 * (v - ret) ** 2) - c.entropy_cost * mean(entropy)

  def _update(self, state: PPOState) -> PPOState:
    c, b = self.config, state.buffer
    adv, ret, valid = self._advantages(state)
    m = valid.reshape(-1).astype(jnp.float32)
    flat = lambda x: x.reshape((-1,) + x.shape[2:])
    adv = flat(adv)
    mu = jnp.sum(adv * m) / jnp.maximum(jnp.sum(m), 1.0)
    sd = jnp.sqrt(jnp.sum(((adv - mu) * m) ** 2) / jnp.maximum(jnp.sum(m), 1.0))
    data = (flat(b.obs), flat(b.action), flat(b.logp), (adv - mu) / (sd + 1e-8), flat(ret), m)
    total = m.shape[0]
    n_batches = min(c.minibatches, total)  # A probe's few worlds may hold fewer transitions.
    size = total // n_batches
    opt = self._optimizer()
    key = jax.random.fold_in(state.key, state.updates)

    def minibatch(carry, idx):
      params, opt_state = carry
      batch = jax.tree.map(lambda x: x[idx], data)
      grads = jax.grad(self._loss)(params, state, batch)
      updates, opt_state = opt.update(grads, opt_state, params)
      return (optax.apply_updates(params, updates), opt_state), None

    def epoch(carry, k):
      idx = jax.random.permutation(k, total)[:size * n_batches].reshape(n_batches, size)
      return jax.lax.scan(minibatch, carry, idx)[0], None

    (params, opt_state), _ = jax.lax.scan(epoch, ((state.actor, state.critic), state.opt),
                                          jax.random.split(key, c.epochs))
    # The normalizer takes this rollout's features after the update (Chan et al.'s merge).
    x, w = flat(b.obs), m[:, None]
    n_b = jnp.sum(m)
    mean_b = jnp.sum(x * w, 0) / jnp.maximum(n_b, 1.0)
    m2_b = jnp.sum(((x - mean_b) * w) ** 2, 0)
    n_a, n_ab = state.norm_count, state.norm_count + n_b
    delta = mean_b - state.norm_mean
    mean = state.norm_mean + delta * n_b / jnp.maximum(n_ab, 1.0)
    m2 = state.norm_m2 + m2_b + delta ** 2 * n_a * n_b / jnp.maximum(n_ab, 1.0)
    return state._replace(actor=params[0], critic=params[1], opt=opt_state, norm_count=n_ab,
                          norm_mean=mean, norm_m2=m2,
                          buffer=b._replace(count=jnp.zeros_like(b.count)),
                          updates=state.updates + 1)
