"""`FlipperStairs-v0`: the paper's MDP as a Gymnasium environment on C MuJoCo.

  import gymnasium as gym
  import mjx_flipper  # registers FlipperStairs-v0
  env = gym.make("FlipperStairs-v0", render_mode="rgb_array")
  obs, info = env.reset(seed=0)
  obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

Actions: `Discrete(25)`, the (front, rear) flipper pairs of `spec.FLIPPER_ANGLES`. One step
is one decision, as in `mjx_flipper.envs.functional` (same rules: `task.tick` and
`task.decide`, run on one C MuJoCo world). Observation: a `Dict` of the raw features
(`ranges` (12,) m with no-hit as `MAX_RANGE`, `roll`/`pitch` (1,) deg, `moved_forward`
(0/1), `flippers` (4,) deg, `rates` (2,) the gyro's roll and pitch rates in deg/s) and the
discrete `state` index of the state spec. `terminated`:
goal or tip-over; `truncated`: the 40 s limit or a NaN/exploded state.

A learned policy (a table or a PPO network) runs on it as a policy of the observation (a
run directory or an exported `policy.npz`; the env then uses the policy's state spec, so
`obs["state"]` indexes a table):

  env = gym.make("FlipperStairs-v0", policy="policy.npz")
  obs, _ = env.reset(seed=0)
  obs, *_ = env.step(env.unwrapped.policy(obs))
"""

from __future__ import annotations

import dataclasses
import json
import weakref

import gymnasium
import jax.numpy as jnp
import mujoco
import numpy as np
from gymnasium import spaces

from mjx_flipper.core import measure, randomize, spec, task, world
from mjx_flipper.io import gl, plugins
from mjx_flipper.physics import sim
from terrains import families
from terrains import stairs as stairs_lib

MAX_RANGE = measure.MAX_RANGE  # Reported for "no hit" (inf does not fit a Box).
GYRO_RANGE = 2000.0  # deg/s: the full scale of common MEMS IMU gyros (e.g. +-2000 dps).

# A family draws a new stair each reset (`terrains.families`); a preset is the same stair.
def terrains() -> tuple[str, ...]:
  return (*families.names(), "single-step", "multi-step")


def _checked(cfg: task.EnvConfig) -> task.EnvConfig:
  """`cfg` if config.json could hold it (the same schema: types, signs, physical ranges),
  else ValueError naming the field."""
  from mjx_flipper.io import schema
  from mjx_flipper.training import policy_files, run_config
  try:
    run_config.env_config_from({"env": json.loads(json.dumps(dataclasses.asdict(cfg)))})
  except schema.SchemaError as e:
    raise ValueError(f"FlipperStairs-v0 cfg: {e}") from None
  return cfg


class FlipperStairsEnv(gymnasium.Env):
  metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

  def __init__(self, cfg: task.EnvConfig = task.EnvConfig(), render_mode=None,
               terrain: str = "random", policy: str | None = None):
    plugins.load()  # Plug-in terrains and agents, as every command loads them.
    cfg = _checked(cfg)
    self.policy = None if policy is None else LearnedPolicy(policy)
    if self.policy is not None:
      cfg = dataclasses.replace(cfg, state=self.policy.state_spec)
    self.cfg = cfg
    if terrain not in terrains():  # At make(), not at the first reset().
      raise ValueError(f"terrain {terrain!r}: choose one of {', '.join(terrains())}")
    self.terrain = terrain
    self.render_mode = render_mode
    if render_mode == "rgb_array":
      gl.require_offscreen()  # Fail at make(), with what to install, not at the first frame.
    self.action_space = spaces.Discrete(spec.N_ACTIONS)
    n_rf = len(world.robot.RANGEFINDERS)
    self.observation_space = spaces.Dict({
        "ranges": spaces.Box(0.0, MAX_RANGE, (n_rf,), np.float32),
        "roll": spaces.Box(-180.0, 180.0, (1,), np.float32),
        "pitch": spaces.Box(-90.0, 90.0, (1,), np.float32),
        "moved_forward": spaces.Discrete(2),
        "flippers": spaces.Box(-180.0, 180.0, (4,), np.float32),
        "state": spaces.Discrete(cfg.state.n_states),
        # The gyro's roll and pitch rates, deg/s, within a MEMS gyro's usual full scale.
        "rates": spaces.Box(-GYRO_RANGE, GYRO_RANGE, (2,), np.float32),
    })
    self._sim = None
    self._renderer = None

  # -- helpers -------------------------------------------------------------------------------
  def _meas(self):
    m = self._sim.measurement()
    batch = lambda x: jnp.asarray(np.asarray(x, np.float32))[None]
    return measure.Measurement(*(batch(x) for x in m)), m

  def _obs(self, m: measure.Measurement, index: int, moved_forward: bool) -> dict:
    f32 = lambda x: np.asarray(x, np.float32).reshape(-1)
    return {"ranges": np.minimum(f32(m.ranges), MAX_RANGE), "roll": f32(m.roll),
            "pitch": np.clip(f32(m.pitch), -90, 90), "moved_forward": int(moved_forward),
            "flippers": f32(m.flippers), "state": int(index),
            "rates": np.clip(f32(m.rates), -GYRO_RANGE, GYRO_RANGE)}

  def _stair(self) -> stairs_lib.Stair:
    if self.terrain in families.names():
      return families.sample(self.terrain, self.np_random)  # A direction of the family's.
    direction = "climb" if self.np_random.random() < 0.5 else "descend"
    return stairs_lib.preset(self.terrain, direction)

  # -- Gymnasium API -------------------------------------------------------------------------
  def reset(self, *, seed=None, options=None):
    super().reset(seed=seed)
    stair = self._stair()
    self._sim = sim.CpuSim(stair)  # The belts start at the first step's `apply`.
    meas, m = self._meas()
    index = int(self.cfg.state.index(meas.ranges, meas.roll, meas.pitch,
                                     jnp.zeros((1,), bool))[0])
    self._task = task.init_env_state(randomize.stairs_of([stair]), meas.pos)._replace(
        state=jnp.array([index], jnp.int32))
    return self._obs(m, index, False), {"stair_rise": float(stair.rise),
                                        "stair_tread": float(stair.tread),
                                        "direction": stair.direction}

  def step(self, action):
    if self._sim is None:
      raise RuntimeError("call reset() before step()")
    # An integer (Python or NumPy, 0-d arrays too) in [0, 25): no silent 2.7 -> 2 or "3" -> 3.
    if isinstance(action, (bool, np.bool_)) or not isinstance(action, (int, np.integer)) and not (
        isinstance(action, np.ndarray) and action.shape == () and
        np.issubdtype(action.dtype, np.integer)):
      raise TypeError(f"action must be an integer in [0, {spec.N_ACTIONS}), got {action!r}")
    action = int(action)
    if not self.action_space.contains(action):
      raise ValueError(f"action {action} is not in Discrete({spec.N_ACTIONS})")
    meas, _ = self._meas()
    start_x = float(meas.pos[0, 0])
    start = task.Transition.start(self._task.state, meas)
    ts = task.jit_decide(self._task, start, meas, jnp.array([action], jnp.int32))
    front, rear = (float(x) for x in spec.action_angles(jnp.asarray(action)))
    cs = self._sim
    while True:
      cs.apply(sim.Command(front, rear, self.cfg.speed))
      cs.advance(self.cfg.substeps)
      meas, m = self._meas()
      ts, tr = task.jit_tick(self.cfg, ts, meas, jnp.array([sim.healthy(cs.data)]))
      if bool(tr.decide[0]):
        break
    self._task = ts._replace(state=tr.s_next)
    obs = self._obs(m, int(tr.s_next[0]), float(m.pos[0]) > start_x)
    reward = 0.0 if bool(tr.bad[0]) else float(tr.reward[0])
    terminated = bool(tr.terminal[0])
    truncated = bool(tr.done[0]) and not terminated
    info = {"success": bool(tr.success[0]), "tipped": bool(tr.tipped[0]),
            "bad": bool(tr.bad[0]), "episode_return": float(ts.episode_return[0])}
    return obs, reward, terminated, truncated, info

  def render(self):
    if self.render_mode != "rgb_array" or self._sim is None:
      return None
    if self._renderer is None:
      gl.require_offscreen()
      try:
        self._renderer = mujoco.Renderer(self._sim.model, 240, 320)
      except Exception as e:  # GL load errors come in many types.
        raise gl.RenderError(f"cannot render offscreen ({type(e).__name__}: {e}); "
                             f"{gl.HINT}") from None
      # Closed at interpreter exit if the user never calls `close`: after the GL library's
      # module is torn down, the renderer's own __del__ prints tracebacks.
      self._close_at_exit = weakref.finalize(self, self._renderer.close)
    self._renderer.update_scene(self._sim.data, camera="side")
    return self._renderer.render()

  def close(self):
    if self._renderer is not None:
      self._close_at_exit()  # Closes it, once.
      self._renderer = None


class LearnedPolicy:
  """A learned policy (a table or a network, `mjx_flipper.evaluation.policy`) of this env's
  observations: `policy(obs) -> action`.

  `path`: a training run directory or an exported `policy.npz` (`mjx_flipper.export`),
  checked against this robot. Greedy (the highest score, ties to the first, as in training's
  greedy mode), or sampled (eq. 2 at the table's T; a network's own softmax) with
  `greedy=False`.
  """

  def __init__(self, path, greedy: bool = True, seed: int = 0):
    from mjx_flipper.training import policy_files
    self.policy = policy_files.load_policy(path)
    self.state_spec = self.policy.state_spec
    self.greedy, self.rng = greedy, np.random.default_rng(seed)

  def __call__(self, obs: dict) -> int:
    from mjx_flipper.evaluation import policy
    if self.policy.kind == "table":  # It reads the state index alone.
      o = task.Observation(None, None, None, None, None, int(obs["state"]), None)
    else:
      ranges = np.asarray(obs["ranges"], np.float32)
      o = task.Observation(np.where(ranges >= MAX_RANGE, np.inf, ranges),
                           float(np.asarray(obs["roll"]).reshape(-1)[0]),
                           float(np.asarray(obs["pitch"]).reshape(-1)[0]),
                           bool(obs["moved_forward"]), np.asarray(obs["flippers"], np.float32),
                           int(obs["state"]), np.asarray(obs["rates"], np.float32))
    return policy.pick_action(self.policy.scores(o), self.greedy, self.rng,
                              self.policy.temperature)

