"""The paper's task, identical for every physics backend and every learner.

Each control tick, every env's sensors are read; an env *decides* when its base has moved
`decision_distance` since its last decision, after `decision_timeout`, or when its episode ends
(goal, tip-over, time limit, or a non-finite state). `tick` is the task's side of a control
tick (observation, reward eqs. 3-5, termination), `decide` starts the next transition with the
agent's action, `reset` starts a new episode on a new stair, `episodes_of` records the ones
that ended. The trainer's tick (`train_tick`, any agent of `agents`), the functional env
(`envs`), the Gymnasium env (`gym`) and the C controller (`policy`) all run these functions, so
the MDP exists once. The task knows no agent: an agent sees `Observation`s and `Transition`s.

Everything here is written for a batch of n envs (leading axis) and is jittable.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp

import mjx_flipper
from mjx_flipper.core import measure, reward, spec, world
from terrains import shapes

CLIMB, DESCEND = 0, 1


@dataclasses.dataclass(frozen=True)
class EnvConfig:
  """Task settings shared by both backends (seconds, metres, degrees), and how the agent is
  run (`learn`, `greedy`); the agent's own settings live with it (`agents`)."""

  state: spec.StateSpec = spec.StateSpec()
  reward: reward.RewardConfig = reward.RewardConfig()
  world: world.WorldConfig = world.WorldConfig()
  control_dt: float = 0.1  # One control tick.
  decision_distance: float = 0.3  # Decide each time the base moved this far ...
  decision_timeout: float = 3.0  # ... or after this long.
  flipper_settled_deg: float = 3.0  # The flipper move ends within this of the target ...
  flipper_move_timeout: float = 1.5  # ... or after this long.
  episode_time: float = 40.0  # Time limit of an episode.
  speed: float = mjx_flipper.DRIVE_SPEED  # Operator's forward command (m/s).
  schedule: str = "paper"  # paper: Table I blocks; mixed: climb or descend per episode.
  block_episodes: int = 100  # Table I: climb/descend blocks of this many completed episodes.
  terrain: str = "random"
  learn: bool = True  # False: the table is only used (evaluation, parity runs).
  greedy: bool = False  # True: highest Q instead of Boltzmann sampling.
  # What config.json and the Gym env accept (`io.schema`): (lowest, highest, why).
  RANGES: ClassVar[dict] = {
      "control_dt": (0.005, 1.0, "s: a flipper controller's tick, 200 Hz to 1 Hz"),
      "decision_distance": (0.01, 5.0, "m driven between decisions"),
      "decision_timeout": (0.1, 120.0, "s between decisions"),
      "flipper_settled_deg": (0.1, 45.0, "deg from the target"),
      "flipper_move_timeout": (0.1, 60.0, "s for a flipper move"),
      "episode_time": (1.0, 3600.0, "s: an episode of up to an hour"),
      "speed": (0.01, 3.0, "m/s: a crawler's forward command"),
  }

  def __post_init__(self):
    if 0 < self.control_dt < self.world.robot.timestep:  # (Its sign: `RANGES`.)
      raise ValueError(f"control_dt {self.control_dt} s is shorter than the physics step "
                       f"{self.world.robot.timestep} s")

  @property
  def substeps(self) -> int:
    return max(1, round(self.control_dt / self.world.robot.timestep))


class Stairs(NamedTuple):
  """Per-env terrain parameters (n,): step count, rise, tread (m), direction (0 climb), and the
  terrain's kind (`terrains.shapes.KINDS`: 0 a stair) and rubble seed. A gap, a ramp or rubble
  reads count / rise / tread as `terrains.shapes` says (a ditch's depth and width, a slope's
  height and run, ridges' number, top height and spacing)."""

  n_steps: jax.Array
  rise: jax.Array
  tread: jax.Array
  direction: jax.Array
  kind: jax.Array
  seed: jax.Array


class EnvState(NamedTuple):
  """Per-env task bookkeeping; every field has a leading env axis (n, ...)."""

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


class Observation(NamedTuple):
  """What the robot senses now (leading axis n, or none for one world): the continuous
  features and their state index in the run's `spec.StateSpec`.

  ranges: (n, 12) rangefinder distances, m (inf: no hit).  roll, pitch: (n,) deg.
  moved_forward: (n,) bool, the base moved forward since the last decision (the GPS bit).
  flippers: (n, 4) flipper angles, deg.  index: (n,) int32 state index.
  rates: (n, 2) the IMU gyro's roll and pitch rates, deg/s.
  """

  ranges: jax.Array
  roll: jax.Array
  pitch: jax.Array
  moved_forward: jax.Array
  flippers: jax.Array
  index: jax.Array
  rates: jax.Array


class Transition(NamedTuple):
  """What one control tick did to each env's episode (leading axis n); see `tick`."""

  decide: jax.Array  # bool: the env takes a new decision now
  learn: jax.Array  # bool: ... and closes a transition to learn from (not its first, finite)
  first: jax.Array  # bool: no decision yet this episode
  obs: Observation  # what the env senses now (the next state of a closing transition)
  reward: jax.Array  # eqs. 3-5 of the transition that closes (valid where `learn`)
  terminal: jax.Array  # bool: goal or tip-over (no bootstrap); the time limit truncates
  done: jax.Array  # bool: the episode ended (goal, tip-over, time limit, bad state)
  success: jax.Array
  tipped: jax.Array
  bad: jax.Array  # bool: NaN/inf or exploded physics state

  @property
  def s_next(self):
    """(n,) int32: the state index now."""
    return self.obs.index

  @staticmethod
  def start(state, meas: measure.Measurement) -> Transition:
    """A decision taken now in state `state` (n,) int32 on the reading `meas`, closing nothing
    (the envs' step)."""
    no = jnp.zeros(state.shape, bool)
    obs = Observation(meas.ranges, meas.roll, meas.pitch, no, meas.flippers, state, meas.rates)
    return Transition(~no, no, no, obs, jnp.zeros(state.shape), no, no, no, no, no)


def goal_x(stair: Stairs):
  return world.goal_x(shapes.last_edge(jnp, stair.kind, stair.n_steps, stair.rise, stair.tread,
                                       stair.direction, stair.seed))


def start_height(stair: Stairs):
  """(n,) height of each env's start landing, m."""
  return shapes.start_height(jnp, stair.kind, stair.n_steps, stair.rise, stair.tread,
                             stair.direction)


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


def tick(cfg: EnvConfig, env: EnvState, meas: measure.Measurement, finite
         ) -> tuple[EnvState, Transition]:
  """The task's side of a control tick, after the physics stepped: flipper-move bookkeeping,
  the decision rule, goal / tip / time / bad-state ends, the observation and the reward.

  Args:
    meas: the sensors after this tick's physics, each with leading axis (n,).
    finite: (n,) bool, False where the physics state is NaN/inf or exploded.

  Returns the env state with its clocks advanced (decision fields untouched: `decide` writes
  them once the agent chose) and the tick's `Transition`.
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
  tipped = finite & reward.tipped(rcfg, meas.roll, meas.pitch)
  timeout = ep_time >= cfg.episode_time
  done = success | tipped | timeout | ~finite
  first = env.action < 0
  decide = (moved >= cfg.decision_distance) | (since >= cfg.decision_timeout) | done | first

  moved_forward = (progress > 0) & ~first  # No previous decision to have moved from.
  safe = lambda x: jnp.where(finite, x, 0.0)  # Keep NaNs out of the table's arithmetic.
  s_next = cfg.state.index(jnp.where(finite[:, None], meas.ranges, jnp.inf), safe(meas.roll),
                           safe(meas.pitch), moved_forward,
                           jnp.where(first, 0.0, safe(meas.pitch) - env.decision_pitch),
                           jnp.where(first, spec.action_of(0.0, 0.0), env.action))
  r = reward.total(rcfg, safe(progress), safe(meas.roll), safe(meas.pitch),
                   safe(meas.yaw - env.decision_yaw),
                   jnp.where(settled, settle_pitch, safe(meas.pitch)) - env.decision_pitch,
                   safe(meas.pitch) - jnp.where(settled, settle_pitch, safe(meas.pitch)))
  r = r + jnp.where(success, rcfg.goal_bonus, 0.0)
  learn = decide & ~first & finite
  obs = Observation(meas.ranges, meas.roll, meas.pitch, moved_forward, meas.flippers, s_next,
                    meas.rates)
  env = env._replace(settle_pitch=settle_pitch, settled=settled, since_decision=since,
                     episode_time=ep_time,
                     episode_return=env.episode_return + jnp.where(learn, r, 0.0),
                     decisions=env.decisions + learn.astype(jnp.int32))
  return env, Transition(decide, learn, first, obs, r, success | tipped, done, success,
                         tipped, done & ~finite)


def decide(env: EnvState, tr: Transition, meas: measure.Measurement, action) -> EnvState:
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
  """The record of the episodes that `tr` ended (`env` from `tick`)."""
  return Episodes(tr.done, env.stair.direction, env.stair.rise, env.stair.tread, env.decisions,
                  env.episode_return, tr.success, tr.tipped, tr.bad, env.episode_time)


def reset(env: EnvState, done, new_stairs: Stairs, pos) -> EnvState:
  """Fresh episode state on `new_stairs` where `done` (n,), from base positions `pos` (n, 3)."""
  fresh = init_env_state(new_stairs, pos)
  n = done.shape[0]
  return jax.tree.map(
      lambda f, s: jnp.where(done.reshape((n,) + (1,) * (s.ndim - 1)), f, s), fresh, env)


# Compiled once for the callers that step one C MuJoCo world at a time (`policy`, `gym`).
jit_tick = jax.jit(tick, static_argnums=0)
jit_decide = jax.jit(decide)
