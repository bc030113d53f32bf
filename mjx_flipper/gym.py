"""`FlipperStairs-v0`: the paper's MDP as a Gymnasium environment on C MuJoCo.

  import gymnasium as gym
  import mjx_flipper.gym  # registers FlipperStairs-v0
  env = gym.make("FlipperStairs-v0", render_mode="rgb_array")
  obs, info = env.reset(seed=0)
  obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

Actions: `Discrete(25)`, the (front, rear) flipper pairs of `spec.FLIPPER_ANGLES`. One step
is one decision, as in `mjx_flipper.envs` (same rules: `learner.task_tick` and
`learner.task_decide`, run on one C MuJoCo world). Observation: a `Dict` of the raw features
(`ranges` (12,) m with no-hit as `MAX_RANGE`, `roll`/`pitch` (1,) deg, `moved_forward`
(0/1), `flippers` (4,) deg) and the discrete `state` index of the state spec. `terminated`:
goal or tip-over; `truncated`: the 40 s limit or a NaN/exploded state.
"""

from __future__ import annotations

import gymnasium
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from gymnasium import spaces

from mjx_flipper import learner, measure, sim, spec, world
from terrains import stairs as stairs_lib

MAX_RANGE = measure.MAX_RANGE  # Reported for "no hit" (inf does not fit a Box).


class FlipperStairsEnv(gymnasium.Env):
  metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

  def __init__(self, cfg: learner.EnvConfig = learner.EnvConfig(), render_mode=None,
               terrain: str = "random"):
    self.cfg = cfg
    self.terrain = terrain  # "random" (the training distribution) or a stairs preset name.
    self.render_mode = render_mode
    self.action_space = spaces.Discrete(spec.N_ACTIONS)
    n_rf = len(world.robot.RANGEFINDERS)
    self.observation_space = spaces.Dict({
        "ranges": spaces.Box(0.0, MAX_RANGE, (n_rf,), np.float32),
        "roll": spaces.Box(-180.0, 180.0, (1,), np.float32),
        "pitch": spaces.Box(-90.0, 90.0, (1,), np.float32),
        "moved_forward": spaces.Discrete(2),
        "flippers": spaces.Box(-180.0, 180.0, (4,), np.float32),
        "state": spaces.Discrete(cfg.state.n_states),
    })
    self._task_tick = jax.jit(lambda e, m, f: learner.task_tick(cfg, e, m, f))
    self._decide = jax.jit(learner.task_decide)
    self._sim = None
    self._renderer = None

  # -- helpers -------------------------------------------------------------------------------
  def _meas(self):
    m = self._sim.measurement()
    batch = lambda x: jnp.asarray(np.asarray(x, np.float32))[None]
    return measure.Measurement(batch(m.ranges), batch(m.roll), batch(m.pitch), batch(m.yaw),
                               batch(m.pos), batch(m.flippers)), m

  def _obs(self, m: measure.Measurement, index: int, moved_forward: bool) -> dict:
    f32 = lambda x: np.asarray(x, np.float32).reshape(-1)
    return {"ranges": np.minimum(f32(m.ranges), MAX_RANGE), "roll": f32(m.roll),
            "pitch": np.clip(f32(m.pitch), -90, 90), "moved_forward": int(moved_forward),
            "flippers": f32(m.flippers), "state": int(index)}

  def _stair(self) -> stairs_lib.Stair:
    direction = "climb" if self.np_random.random() < 0.5 else "descend"
    if self.terrain == "random":
      return stairs_lib.random_stairs(self.np_random, direction)
    return stairs_lib.preset(self.terrain, direction)

  # -- Gymnasium API -------------------------------------------------------------------------
  def reset(self, *, seed=None, options=None):
    super().reset(seed=seed)
    stair = self._stair()
    self._sim = sim.CpuSim(stair)
    self._sim.model.geom_surfacevel[self._sim.ids.track_geoms] = world.track_surfacevel(
        self.cfg.speed, 0.0, self.cfg.world.robot)
    meas, m = self._meas()
    index = int(self.cfg.state.index(meas.ranges, meas.roll, meas.pitch,
                                     jnp.zeros((1,), bool))[0])
    climb = stair.direction == "climb"
    rise = float(stair.rise)
    stair_arr = learner.Stairs(jnp.array([int(np.sum(np.diff(stair.edges) > 0)) + 1]),
                               jnp.array([rise], jnp.float32),
                               jnp.array([float(stair.tread)], jnp.float32),
                               jnp.array([learner.CLIMB if climb else learner.DESCEND]))
    self._task = learner.init_env_state(stair_arr, meas.pos)._replace(
        state=jnp.array([index], jnp.int32))
    return self._obs(m, index, False), {"stair_rise": rise, "stair_tread": float(stair.tread),
                                        "direction": stair.direction}

  def step(self, action):
    if self._sim is None:
      raise RuntimeError("call reset() before step()")
    action = int(action)
    if not self.action_space.contains(action):
      raise ValueError(f"action {action} is not in Discrete({spec.N_ACTIONS})")
    meas, _ = self._meas()
    start_x = float(meas.pos[0, 0])
    one = jnp.ones((1,), bool)
    zero = jnp.zeros((1,), bool)
    start = learner.Transition(one, zero, zero, self._task.state, jnp.zeros((1,)), zero, zero,
                               zero, zero, zero)
    task = self._decide(self._task, start, meas, jnp.array([action], jnp.int32))
    front, rear = (float(x) for x in spec.action_angles(jnp.asarray(action)))
    cs = self._sim
    n_sub = self.cfg.substeps
    while True:
      cs.apply(sim.Command(front, rear, self.cfg.speed))
      mujoco.mj_step(cs.model, cs.data, nstep=n_sub)
      d = cs.data
      finite = bool(np.all(np.isfinite(d.qpos)) and np.all(np.abs(d.qvel) < 1e3)
                    and d.qpos[2] > -2.0)
      meas, m = self._meas()
      task, tr = self._task_tick(task, meas, jnp.array([finite]))
      if bool(tr.decide[0]):
        break
    self._task = task._replace(state=tr.s_next)
    obs = self._obs(m, int(tr.s_next[0]), float(m.pos[0]) > start_x)
    reward = 0.0 if bool(tr.bad[0]) else float(tr.reward[0])
    terminated = bool(tr.terminal[0])
    truncated = bool(tr.done[0]) and not terminated
    info = {"success": bool(tr.success[0]), "tipped": bool(tr.tipped[0]),
            "bad": bool(tr.bad[0]), "episode_return": float(task.episode_return[0])}
    return obs, reward, terminated, truncated, info

  def render(self):
    if self.render_mode != "rgb_array" or self._sim is None:
      return None
    if self._renderer is None:
      from mjx_flipper import video
      video.ensure_backend()
      self._renderer = mujoco.Renderer(self._sim.model, 240, 320)
    self._renderer.update_scene(self._sim.data, camera="side")
    return self._renderer.render()

  def close(self):
    if self._renderer is not None:
      self._renderer.close()
      self._renderer = None


gymnasium.register(id="FlipperStairs-v0", entry_point="mjx_flipper.gym:FlipperStairsEnv",
                   max_episode_steps=None)
