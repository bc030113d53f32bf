"""What happens between physics ticks, identical for every physics backend.

Each control tick, every env's sensors are read; an env *decides* when its base has moved
`decision_distance` since its last decision, after `decision_timeout`, or when its episode ends.
The task's side of that (`task_tick`, `task_decide`, `task_reset`: observation, reward,
termination, episodes) is separate from the agent's, so other learners reuse it through
`mjx_flipper.envs` and `mjx_flipper.gym`. `tick` joins it to the paper's tabular agent: a
deciding env closes its transition (TD error) and picks a new flipper action by Boltzmann
sampling; the Q-table gets one masked, averaged scatter per tick. Envs whose episode ended
(goal, tip-over, time limit, or a non-finite state) are flagged for reset with a freshly
sampled stair. The physics backends (`mjx_backend`, `cpu_backend`) only step the worlds.

Everything here is written for a batch of n envs (leading axis) and is jittable.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjx_flipper import measure, qlearning, reward, spec, world
from terrains import stairs as stairs_lib

CLIMB, DESCEND = 0, 1
SCHEDULES = ("paper", "mixed", "climb", "descend")
TERRAINS = ("random", "single-step", "multi-step", "lidar")


@dataclasses.dataclass(frozen=True)
class EnvConfig:
  """Task settings shared by both backends (seconds, metres, degrees)."""

  state: spec.StateSpec = spec.StateSpec()
  reward: reward.RewardConfig = reward.RewardConfig()
  q: qlearning.QConfig = qlearning.QConfig()
  world: world.WorldConfig = world.WorldConfig()
  control_dt: float = 0.1  # One control tick.
  decision_distance: float = 0.3  # Decide each time the base moved this far ...
  decision_timeout: float = 3.0  # ... or after this long.
  flipper_settled_deg: float = 3.0  # The flipper move ends within this of the target ...
  flipper_move_timeout: float = 1.5  # ... or after this long.
  episode_time: float = 40.0  # Time limit of an episode.
  speed: float = 0.3  # Operator's forward command (m/s).
  schedule: str = "paper"  # paper: Table I blocks; mixed: climb or descend per episode.
  block_episodes: int = 100  # Table I: climb/descend blocks of this many completed episodes.
  terrain: str = "random"
  learn: bool = True  # False: the table is only used (evaluation, parity runs).
  greedy: bool = False  # True: highest Q instead of Boltzmann sampling.

  @property
  def substeps(self) -> int:
    return max(1, round(self.control_dt / self.world.robot.timestep))


class Stairs(NamedTuple):
  """Per-env stair parameters (n,): step count, rise, tread (m), direction (0 climb)."""

  n_steps: jax.Array
  rise: jax.Array
  tread: jax.Array
  direction: jax.Array


class EnvState(NamedTuple):
  """Per-env learner bookkeeping; every field has a leading env axis (n, ...)."""

  stair: Stairs
  state: jax.Array  # int32 state index at the last decision
  action: jax.Array  # int32 current action; -1 before the first decision
  decision_pos: jax.Array  # (n, 3) base position at the last decision
  decision_yaw: jax.Array
  decision_pitch: jax.Array
  settle_pitch: jax.Array  # pitch when the flipper move ended
  settled: jax.Array  # bool
  since_decision: jax.Array  # s
  episode_time: jax.Array  # s
  episode_return: jax.Array
  decisions: jax.Array  # int32, this episode


class TrainState(NamedTuple):
  """Q-table, RNG and counters: everything learning carries between ticks."""

  q: jax.Array  # (n_states, 25) float32
  key: jax.Array
  episodes: jax.Array  # int32, completed episodes
  successes: jax.Array
  tips: jax.Array
  bad_resets: jax.Array  # envs reset for a NaN/inf or exploded state
  decisions: jax.Array
  ticks: jax.Array


class Episodes(NamedTuple):
  """Per-env record of episodes that ended this tick (valid where `done`)."""

  done: jax.Array
  direction: jax.Array
  rise: jax.Array
  tread: jax.Array
  decisions: jax.Array
  ret: jax.Array
  success: jax.Array
  tipped: jax.Array
  bad: jax.Array
  time: jax.Array


def init_train_state(cfg: EnvConfig, key) -> TrainState:
  zero = lambda: jnp.zeros((), jnp.int32)  # One buffer each: the train state is donated.
  q = jnp.zeros((cfg.state.n_states, spec.N_ACTIONS), jnp.float32)
  return TrainState(q, key, zero(), zero(), zero(), zero(), zero(), zero())


def sample_stairs(cfg: EnvConfig, key, n: int, episodes_done) -> Stairs:
  """New stairs for n envs: the terrain's geometry and the schedule's direction."""
  k_rise, k_tread, k_dir = jax.random.split(key, 3)
  if cfg.terrain == "random":
    rise = jax.random.uniform(k_rise, (n,), minval=stairs_lib.RANDOM_RISE[0],
                              maxval=stairs_lib.RANDOM_RISE[1])
    tread = jax.random.uniform(k_tread, (n,), minval=stairs_lib.RANDOM_TREAD[0],
                               maxval=stairs_lib.RANDOM_TREAD[1])
    n_steps = jnp.full((n,), stairs_lib.RANDOM_STEPS, jnp.int32)
  else:
    steps, r, t = terrain_steps(cfg.terrain, cfg.world.n_boxes)
    n_steps = jnp.full((n,), steps, jnp.int32)
    rise, tread = jnp.full((n,), r), jnp.full((n,), t)
  if cfg.schedule == "paper":  # Table I: blocks of climbs, then descents, alternating.
    direction = jnp.full((n,), (episodes_done // cfg.block_episodes) % 2, jnp.int32)
  elif cfg.schedule == "mixed":
    direction = jax.random.bernoulli(k_dir, 0.5, (n,)).astype(jnp.int32)
  else:
    direction = jnp.full((n,), CLIMB if cfg.schedule == "climb" else DESCEND, jnp.int32)
  return Stairs(n_steps, rise.astype(jnp.float32), tread.astype(jnp.float32), direction)


def terrain_steps(terrain: str, n_boxes: int) -> tuple[int, float, float]:
  """(steps, rise, tread) of a fixed training terrain. The LiDAR stair is trained as the
  regular stair of its reconstruction's mean rise and tread (its steps differ by < 1 cm)."""
  if terrain == "lidar":
    from terrains import lidar
    s = lidar.cached_default_terrain().stair
  else:
    s = stairs_lib.preset(terrain, n_boxes=n_boxes)
  return int(np.sum(np.diff(s.edges) > 0)) + 1, float(s.rise), float(s.tread)


def n_boxes_for(terrain: str) -> int:
  """Boxes the world needs for a training terrain."""
  if terrain in ("random", "single-step", "multi-step"):
    return stairs_lib.RANDOM_STEPS
  return max(stairs_lib.RANDOM_STEPS, terrain_steps(terrain, stairs_lib.RANDOM_STEPS)[0])


def box_centers(stair: Stairs, n_boxes: int):
  """Stair box centres (n, n_boxes, 3), as `terrains.stairs.Stair.box_centers` in JAX."""
  i = jnp.minimum(jnp.arange(n_boxes)[None, :], stair.n_steps[:, None] - 1)
  edges = i * stair.tread[:, None]
  climb = stair.direction[:, None] == CLIMB
  tops = jnp.where(climb, (i + 1), stair.n_steps[:, None] - i) * stair.rise[:, None]
  x = edges + jnp.where(climb, 0.5, -0.5) * stairs_lib.BOX_LENGTH
  return jnp.stack([x, jnp.zeros_like(x), tops - stairs_lib.BOX_HEIGHT / 2], axis=-1)


def goal_x(stair: Stairs):
  return (stair.n_steps - 1) * stair.tread + world.GOAL_MARGIN


def init_env_state(stair: Stairs, pos) -> EnvState:
  n = stair.rise.shape[0]
  zf = jnp.zeros((n,), jnp.float32)
  zi = jnp.zeros((n,), jnp.int32)
  return EnvState(stair, zi, zi - 1, pos, zf, zf, zf, jnp.zeros((n,), bool),
                  jnp.full((n,), 1e3, jnp.float32), zf, zf, zi)


def flipper_targets(env: EnvState):
  """Front and rear targets (n,) deg; 0/0 before the first decision."""
  front, rear = spec.action_angles(jnp.maximum(env.action, 0))
  first = env.action < 0
  return jnp.where(first, 0.0, front), jnp.where(first, 0.0, rear)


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


class Transition(NamedTuple):
  """What one control tick did to each env's episode (leading axis n); see `task_tick`."""

  decide: jax.Array  # bool: the env takes a new decision now
  learn: jax.Array  # bool: ... and closes a transition to learn from (not its first, finite)
  first: jax.Array  # bool: no decision yet this episode
  s_next: jax.Array  # int32 state index now
  reward: jax.Array  # eqs. 3-5 of the transition that closes (valid where `learn`)
  terminal: jax.Array  # bool: goal or tip-over (no bootstrap); the time limit truncates
  done: jax.Array  # bool: the episode ended (goal, tip-over, time limit, bad state)
  success: jax.Array
  tipped: jax.Array
  bad: jax.Array  # bool: NaN/inf or exploded physics state


def task_tick(cfg: EnvConfig, env: EnvState, meas: measure.Measurement, finite
              ) -> tuple[EnvState, Transition]:
  """The task's side of a control tick, after the physics stepped: flipper-move bookkeeping,
  the decision rule, goal / tip / time / bad-state ends, the observation and the reward.

  Returns the env state with its clocks advanced (decision fields untouched: `task_decide`
  writes them once the agent chose) and the tick's `Transition`. Batched over n envs.
  """
  rcfg = cfg.reward
  dt = cfg.control_dt
  since = env.since_decision + dt
  ep_time = env.episode_time + dt
  front_t, rear_t = flipper_targets(env)
  flipper_err = jnp.maximum(jnp.max(jnp.abs(meas.flippers[:, :2] - front_t[:, None]), -1),
                            jnp.max(jnp.abs(meas.flippers[:, 2:] - rear_t[:, None]), -1))
  newly_settled = ~env.settled & ((flipper_err < cfg.flipper_settled_deg)
                                  | (since >= cfg.flipper_move_timeout))
  settle_pitch = jnp.where(newly_settled, meas.pitch, env.settle_pitch)
  settled = env.settled | newly_settled

  progress = meas.pos[:, 0] - env.decision_pos[:, 0]
  moved = jnp.linalg.norm(meas.pos[:, :2] - env.decision_pos[:, :2], axis=-1)
  success = finite & (meas.pos[:, 0] > goal_x(env.stair))
  tipped = finite & ((jnp.abs(meas.roll) > rcfg.roll_limit)
                     | (jnp.abs(meas.pitch) > rcfg.pitch_limit))
  timeout = ep_time >= cfg.episode_time
  done = success | tipped | timeout | ~finite
  first = env.action < 0
  decide = (moved >= cfg.decision_distance) | (since >= cfg.decision_timeout) | done | first

  moved_forward = (progress > 0) & ~first  # No previous decision to have moved from.
  safe = lambda x: jnp.where(finite, x, 0.0)  # Keep NaNs out of the table's arithmetic.
  s_next = cfg.state.index(jnp.where(finite[:, None], meas.ranges, jnp.inf), safe(meas.roll),
                           safe(meas.pitch), moved_forward)
  r = reward.total(rcfg, safe(progress), safe(meas.roll), safe(meas.pitch),
                   safe(meas.yaw - env.decision_yaw),
                   jnp.where(settled, settle_pitch, safe(meas.pitch)) - env.decision_pitch,
                   safe(meas.pitch) - jnp.where(settled, settle_pitch, safe(meas.pitch)))
  learn = decide & ~first & finite
  env = env._replace(settle_pitch=settle_pitch, settled=settled, since_decision=since,
                     episode_time=ep_time,
                     episode_return=env.episode_return + jnp.where(learn, r, 0.0),
                     decisions=env.decisions + learn.astype(jnp.int32))
  return env, Transition(decide, learn, first, s_next, r, success | tipped, done, success,
                         tipped, done & ~finite)


def task_decide(env: EnvState, tr: Transition, meas: measure.Measurement, action) -> EnvState:
  """Where an env decides, starts its next transition with `action` (n,) int32."""
  d = tr.decide
  return env._replace(
      state=jnp.where(d, tr.s_next, env.state), action=jnp.where(d, action, env.action),
      decision_pos=jnp.where(d[:, None], meas.pos, env.decision_pos),
      decision_yaw=jnp.where(d, meas.yaw, env.decision_yaw),
      decision_pitch=jnp.where(d, meas.pitch, env.decision_pitch),
      settle_pitch=jnp.where(d, meas.pitch, env.settle_pitch),
      settled=jnp.where(d, False, env.settled),
      since_decision=jnp.where(d, 0.0, env.since_decision))


def episodes_of(env: EnvState, tr: Transition) -> Episodes:
  """The record of the episodes that `tr` ended (`env` from `task_tick`)."""
  return Episodes(tr.done, env.stair.direction, env.stair.rise, env.stair.tread, env.decisions,
                  env.episode_return, tr.success, tr.tipped, tr.bad, env.episode_time)


def task_reset(env: EnvState, done, new_stairs: Stairs, pos) -> EnvState:
  """Fresh episode state on `new_stairs` where `done` (n,), from base positions `pos` (n, 3)."""
  fresh = init_env_state(new_stairs, pos)
  n = done.shape[0]
  return jax.tree.map(
      lambda f, s: jnp.where(done.reshape((n,) + (1,) * (s.ndim - 1)), f, s), fresh, env)


def tick(cfg: EnvConfig, train: TrainState, env: EnvState, meas: measure.Measurement,
         finite, shard: Shard = Shard()) -> tuple[TrainState, EnvState, Episodes, jax.Array]:
  """Advances task and agent by one control tick, after the physics has been stepped.

  The task (`task_tick`, `task_decide`, `task_reset`) and the paper's tabular agent (TD
  update, Boltzmann action) meet here and only here.

  Args:
    meas: the sensors after this tick's physics, each with leading axis (n,).
    finite: (n,) bool, False where the physics state is NaN/inf or exploded.

  Returns:
    (train, env, episodes, reset): `reset` (n,) flags the envs whose world must be reset; their
    `env.stair` already holds the new stair and the rest of their env state is fresh.
  """
  n = env.action.shape[0]
  env, tr = task_tick(cfg, env, meas, finite)
  a_prev = jnp.maximum(env.action, 0)
  delta = qlearning.td_errors(train.q, env.state, a_prev, tr.reward, tr.s_next, tr.terminal,
                              cfg.q.gamma)
  g = shard.gather
  q = (qlearning.apply_updates(train.q, g(env.state), g(a_prev), g(delta), g(tr.learn),
                               cfg.q.alpha) if cfg.learn else train.q)

  key, k_act, k_stair = jax.random.split(train.key, 3)
  n_all = shard.n_global(n)
  # Noise drawn for all envs and sliced to this block (see `Shard`).
  gumbel = shard.local(jax.random.gumbel(k_act, (n_all, spec.N_ACTIONS)), n)
  new_action = (jnp.argmax(q[tr.s_next], axis=-1).astype(jnp.int32) if cfg.greedy
                else qlearning.actions_from_noise(q[tr.s_next], cfg.q.temperature, gumbel))
  episodes = episodes_of(env, tr)
  new_stairs = jax.tree.map(lambda x: shard.local(x, n),
                            sample_stairs(cfg, k_stair, n_all, train.episodes))
  env_next = task_reset(task_decide(env, tr, meas, new_action), tr.done, new_stairs, meas.pos)
  count = lambda x: shard.total(jnp.sum(x).astype(jnp.int32))
  train_next = TrainState(
      q, key, train.episodes + count(tr.done), train.successes + count(tr.success),
      train.tips + count(tr.tipped), train.bad_resets + count(tr.bad),
      train.decisions + count(tr.learn), train.ticks + 1)
  return train_next, env_next, episodes, tr.done
