"""The public environment APIs: the task's rules, the functional JAX env, the Gymnasium env."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_flipper.core import measure, spec, task

TINY = task.EnvConfig(state=spec.TINY, schedule="mixed")


def _hand_built():
  """Two envs between decisions, and what their sensors read after a tick."""
  n = 2
  stair = task.Stairs(jnp.array([5, 5]), jnp.array([0.1, 0.1]), jnp.array([0.2, 0.2]),
                      jnp.array([task.CLIMB, task.CLIMB]), jnp.zeros(2, int), jnp.zeros(2, int))
  env = task.init_env_state(stair, jnp.array([[0.0, 0.0, 0.13]] * n))
  env = env._replace(action=jnp.array([spec.action_of(0.0, 0.0)] * n, jnp.int32),
                     state=jnp.array([3, 4], jnp.int32), settled=jnp.ones(n, bool),
                     since_decision=jnp.array([1.0, 1.0]), episode_time=jnp.array([5.0, 5.0]))
  meas = measure.Measurement(
      ranges=jnp.full((n, 12), jnp.inf), roll=jnp.array([0.0, 0.0]),
      pitch=jnp.array([12.0, 70.0]), yaw=jnp.array([1.0, -5.0]),
      pos=jnp.array([[0.31, 0.0, 0.15], [0.10, 0.0, 0.2]]), flippers=jnp.zeros((n, 4)),
      rates=jnp.zeros((n, 2)))
  return env, meas


def test_task_tick_rewards_and_ends_as_computed_by_hand():
  env, meas = _hand_built()
  env2, tr = task.tick(TINY, env, meas, jnp.array([True, True]))
  # Env 0 moved 0.31 m >= 0.3: decides. +0.05 distance, +0.05 heading kept (1 deg <= 2),
  # pitch change 0 during the (finished) flipper move, 12 deg during the advance: -1.
  # Env 1 pitched to 70 deg > 68: tip-over, ends and decides. +0.05 distance (0.10 m),
  # -10 pitch limit, -0.05 heading changed (5 deg), -10 for a 70 deg pitch change.
  np.testing.assert_allclose(tr.reward, [0.05 + 0.05 - 1.0, 0.05 - 10.0 - 0.05 - 10.0],
                             atol=1e-6)
  assert tr.decide.tolist() == [True, True] and tr.learn.tolist() == [True, True]
  assert tr.done.tolist() == [False, True] and tr.tipped.tolist() == [False, True]
  assert tr.terminal.tolist() == [False, True] and not tr.success.any()
  np.testing.assert_allclose(env2.episode_time, [5.1, 5.1], atol=1e-6)
  np.testing.assert_allclose(env2.episode_return, tr.reward, atol=1e-6)
  # The decision writes the new action and resets the decision clock.
  after = task.decide(env2, tr, meas, jnp.array([7, 9], jnp.int32))
  assert after.action.tolist() == [7, 9] and after.since_decision.tolist() == [0.0, 0.0]
  np.testing.assert_allclose(after.decision_pos, meas.pos)


def test_a_goal_bonus_is_added_to_the_transition_that_reaches_the_goal_only():
  import dataclasses

  from mjx_flipper.core import reward
  env, meas = _hand_built()
  goal_x = float(task.goal_x(env.stair)[0])  # 4 treads of 0.2 m + the margin.
  meas = meas._replace(pos=jnp.array([[goal_x + 0.01, 0.0, 0.5], [0.31, 0.0, 0.15]]),
                       pitch=jnp.array([12.0, 12.0]))
  bonus = dataclasses.replace(TINY, reward=reward.RewardConfig(goal_bonus=10.0))
  moved = jnp.array([[goal_x - 0.31, 0.0, 0.5], [0.0, 0.0, 0.13]])  # Env 0 moved 0.31 m too.
  env = env._replace(decision_pos=moved)
  _, plain = task.tick(TINY, env, meas, jnp.array([True, True]))
  _, tr = task.tick(bonus, env, meas, jnp.array([True, True]))
  assert tr.success.tolist() == [True, False]
  np.testing.assert_allclose(tr.reward - plain.reward, [10.0, 0.0], atol=1e-6)
  # Both moved 0.31 m with a 12 deg pitch change; env 1's heading changed 5 deg.
  np.testing.assert_allclose(plain.reward, [0.05 + 0.05 - 1.0, 0.05 - 0.05 - 1.0], atol=1e-6)


def test_pitch_rate_and_last_action_features_enter_the_state_index():
  import dataclasses
  env, meas = _hand_built()
  # Env 0 decided at pitch 9 deg holding action 7 and reads 12 now: +3 deg, the "rising"
  # bin 3 of (-8, -2, 2, 8). Env 1 has not decided yet: change 0 (bin 2), pose 0/0 (12).
  env = env._replace(decision_pitch=jnp.array([9.0, 0.0]), action=jnp.array([7, -1]))
  meas = meas._replace(pitch=jnp.array([12.0, 12.0]))
  for base in ("tiny", "step"):
    plain = spec.PRESETS[base].index(meas.ranges, meas.roll, meas.pitch,
                                     jnp.array([True, False]))
    for name, digit in ((f"{base}-pitch-rate", [3, 2]), (f"{base}-last-action", [7, 12])):
      cfg = dataclasses.replace(TINY, state=spec.PRESETS[name])
      radix = cfg.state.radices[-1]
      _, tr = task.tick(cfg, env, meas, jnp.array([True, True]))
      # The extra feature is the least significant digit after the base spec's ones.
      np.testing.assert_array_equal(tr.s_next, np.asarray(plain) * radix + np.array(digit))
  assert spec.PRESETS["tiny-pitch-rate"].n_states == 1296 * 5
  assert spec.PRESETS["tiny-last-action"].n_states == 1296 * 25
  assert spec.PRESETS["step-pitch-rate"].n_states == 960 * 5
  assert spec.PRESETS["step-last-action"].n_states == 960 * 25


def test_task_tick_does_not_decide_mid_move_and_flags_bad_states():
  env, meas = _hand_built()
  meas = meas._replace(pos=jnp.array([[0.1, 0.0, 0.15], [0.1, 0.0, 0.15]]),
                       pitch=jnp.array([5.0, 5.0]))
  _, tr = task.tick(TINY, env, meas, jnp.array([True, False]))
  assert tr.decide.tolist() == [False, True]  # 0.1 m, 1.1 s: not yet; a bad state ends.
  assert tr.bad.tolist() == [False, True] and tr.learn.tolist() == [False, False]


@pytest.fixture(scope="module")
def functional_run():
  """A user's own tabular learner, written only against the public env API, in one jit."""
  from mjx_flipper.envs import functional
  env = functional.make_env(TINY)
  n, steps, alpha, gamma = 4, 6, 0.5, 0.9

  @jax.jit
  def run(key):
    k_reset, k_act = jax.random.split(key)
    state = jax.vmap(env.reset)(jax.random.split(k_reset, n))
    q = jnp.zeros((TINY.state.n_states, env.n_actions))

    def one_step(carry, k):
      state, q = carry
      s = state.obs.index
      a = jax.random.randint(k, (n,), 0, env.n_actions)
      nxt = jax.vmap(env.step)(state, a)
      target = nxt.reward + gamma * jnp.where(nxt.done, 0.0, q[nxt.obs.index].max(-1))
      q = q.at[s, a].add(alpha * (target - q[s, a]))
      return (nxt, q), (s, a, nxt.reward, nxt.obs.index, nxt.done, nxt.info["ticks"],
                        nxt.obs.ranges)

    (state, q), trace = jax.lax.scan(one_step, (state, q), jax.random.split(k_act, steps))
    return state, q, trace

  return run(jax.random.PRNGKey(0)), (n, steps, alpha)


@pytest.mark.slow
def test_functional_env_runs_jitted_and_vmapped(functional_run):
  (state, q, (s, a, r, s_next, done, ticks, ranges)), (n, steps, _) = functional_run
  assert s.shape == (steps, n) and ranges.shape == (steps, n, 12)
  assert np.all(np.asarray(ticks) >= 1)  # Each step ran at least one control tick ...
  assert np.all(np.asarray(ticks) <= 31)  # ... and at most the 3 s timeout (+ float rounding).
  assert np.all(np.isfinite(np.asarray(r)))
  assert np.all((np.asarray(s_next) >= 0) & (np.asarray(s_next) < TINY.state.n_states))
  x = np.asarray(state.data.qpos[:, 0, 0])
  assert np.all(x > -0.885 + 0.3)  # The tracks drove every robot forward from its start.


@pytest.mark.slow
def test_a_users_learner_gets_the_hand_computed_first_update(functional_run):
  (_, q, (s, a, r, s_next, done, _, _)), (n, steps, alpha) = functional_run
  s, a, r = (np.asarray(x) for x in (s, a, r))
  # The first time a (state, action) pair is met, its row is still zero everywhere it
  # bootstraps from only if no other pair updated it earlier; check the first step's pairs
  # that no other env shares: Q = alpha * (r + gamma * max Q(s')) with Q(s') = 0 at step 0.
  pairs = list(zip(s[0].tolist(), a[0].tolist()))
  later = {(int(st), int(ac)) for t in range(1, steps) for st, ac in zip(s[t], a[t])}
  checked = 0
  for k in range(n):
    if pairs.count(pairs[k]) == 1 and pairs[k] not in later:  # Updated once, at step 0 only.
      assert float(q[s[0, k], a[0, k]]) == pytest.approx(alpha * r[0, k], abs=1e-5)
      checked += 1
  assert checked >= 1, "no (state, action) pair was met only once: the check checked nothing"


@pytest.mark.slow
def test_the_functional_env_on_mjx_warp_moves_as_on_mjx_jax():
  """`make_env(impl="warp")`: vmapped by its user over the worlds that share Warp's contact
  pool, each decision runs the ticks the JAX impl's while loop runs and the robots end
  where they do there (within 2 cm), a stall to the 3 s timeout included."""
  from mjx_flipper.envs import functional
  cfg = task.EnvConfig(state=spec.TINY, schedule="climb")
  # Both pairs raised (40/40: climbs 0.07 m steps): one robot stalls at its first step.
  n, raised = 2, spec.action_of(40.0, 40.0)
  traces = {}
  for impl in ("jax", "warp"):
    env = functional.make_env(cfg, impl=impl, num_worlds=n)

    @jax.jit
    def run(key):
      state = jax.vmap(env.reset)(jax.random.split(key, n))

      def decide(state, _):
        state = jax.vmap(env.step)(state, jnp.full((n,), raised, jnp.int32))
        return state, (state.data.qpos[:, 0, :3], state.info["ticks"], state.done)

      return jax.lax.scan(decide, state, None, length=3)[1]

    traces[impl] = [np.asarray(x) for x in run(jax.random.PRNGKey(0))]
  (pos_j, ticks_j, done_j), (pos_w, ticks_w, done_w) = traces["jax"], traces["warp"]
  np.testing.assert_array_equal(ticks_w, ticks_j)
  np.testing.assert_array_equal(done_w, done_j)
  np.testing.assert_allclose(pos_w, pos_j, atol=0.02)
  assert ticks_j.max() == 31 and ticks_j.min() < 31  # A stall held to the bound, and not.
  assert np.all(pos_j[-1, :, 0] > pos_j[0, :, 0] - 0.01)
  with pytest.raises(ValueError, match="num_worlds"):
    functional.make_env(cfg, impl="warp")


def test_gymnasium_env_passes_the_checker_and_resets_reproducibly():
  import gymnasium
  from gymnasium.utils.env_checker import check_env

  import mjx_flipper.envs.gym  # noqa: F401  Registers FlipperStairs-v0.
  env = gymnasium.make("FlipperStairs-v0", cfg=TINY)
  check_env(env.unwrapped, skip_render_check=True)
  a, _ = env.reset(seed=3)
  b, _ = env.reset(seed=3)
  assert all(np.array_equal(a[k], b[k]) for k in a)
  obs, reward, terminated, truncated, info = env.step(spec.action_of(0.0, 0.0))
  assert env.observation_space.contains(obs)
  assert np.isfinite(reward) and isinstance(terminated, bool) and isinstance(truncated, bool)
  assert obs["moved_forward"] == 1  # Flat start, tracks on: it drove forward.
  env.close()


def test_gymnasium_env_climbs_a_low_step_and_ends_with_success():
  from mjx_flipper.envs.gym import FlipperStairsEnv
  env = FlipperStairsEnv(TINY, terrain="multi-step")
  seed = next(k for k in range(20)  # The env draws the direction: take a climb.
              if env.reset(seed=k) and env._sim.stair.direction == "climb")
  env.reset(seed=seed)
  z0 = float(env._sim.data.qpos[2])
  for _ in range(60):
    _, _, terminated, truncated, info = env.step(spec.action_of(20.0, 0.0))
    if terminated or truncated:
      break
  assert terminated and info["success"] and not info["tipped"], info
  rise = env._sim.stair.goal_height - env._sim.stair.start_height
  assert rise > 0.5 and float(env._sim.data.qpos[2]) - z0 > rise - 0.02  # It rose by the stair.


@pytest.mark.parametrize("action, error", [(2.7, TypeError), ("3", TypeError), (True, TypeError),
                                           (25, ValueError), (-1, ValueError)])
def test_gymnasium_env_refuses_actions_that_are_not_one_of_the_25(action, error):
  from mjx_flipper.envs.gym import FlipperStairsEnv
  env = FlipperStairsEnv(TINY)
  env.reset(seed=0)
  with pytest.raises(error):
    env.step(action)
  env.step(np.int64(12))  # NumPy integers are actions.


def test_gymnasium_env_refuses_an_unknown_terrain_at_make():
  import gymnasium

  import mjx_flipper.envs.gym  # noqa: F401
  with pytest.raises(ValueError, match="random"):
    gymnasium.make("FlipperStairs-v0", terrain="mars")


@pytest.mark.parametrize("field, value, words", [
    ("control_dt", -0.1, "not a physical"), ("episode_time", 1e300, "not a physical"),
    ("speed", 30.0, "m/s")])
def test_gymnasium_env_refuses_a_config_that_config_json_could_not_hold(field, value, words):
  import dataclasses

  from mjx_flipper.envs.gym import FlipperStairsEnv
  with pytest.raises(ValueError, match=words):
    FlipperStairsEnv(dataclasses.replace(TINY, **{field: value}))


def test_a_sampled_action_of_a_row_near_float32s_limit_is_no_nan():
  from mjx_flipper.evaluation import policy
  row = np.zeros(25, np.float32)
  row[[3, 7]] = 3e38  # Divided by T 0.2 in float32: inf, and the softmax NaN.
  picks = {policy.pick_action(row, False, np.random.default_rng(k)) for k in range(20)}
  assert picks == {3, 7}
