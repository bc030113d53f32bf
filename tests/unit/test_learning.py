"""Q-learning math, discretization and reward against hand-computed values."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_flipper import agents
from mjx_flipper.agents import tabular
from mjx_flipper.core import reward, spec, task
from mjx_flipper.training import train_tick


def test_q_update_matches_hand_computation_with_duplicates():
  q = jnp.array([[0.0, 1.0, 0.0], [2.0, 0.0, 0.0]])
  s = jnp.array([0, 0, 1, 1])
  a = jnp.array([1, 1, 0, 2])
  r = jnp.array([1.0, 3.0, -1.0, 5.0])
  s_next = jnp.array([1, 1, 0, 0])
  terminal = jnp.array([False, False, True, False])
  mask = jnp.array([True, True, True, False])
  delta = tabular.td_errors(q, s, a, r, s_next, terminal, gamma=0.9)
  # env 0: 1 + 0.9 * max(Q[1]) - Q[0,1] = 1 + 1.8 - 1 = 1.8; env 1: 3 + 1.8 - 1 = 3.8
  # env 2: terminal, -1 - Q[1,0] = -3; env 3: 5 + 0.9 * 1 - 0 = 5.9 (masked out)
  np.testing.assert_allclose(delta, [1.8, 3.8, -3.0, 5.9], rtol=1e-6)
  new = tabular.apply_updates(q, s, a, delta, mask, alpha=0.1)
  expected = np.array([[0.0, 1.0 + 0.1 * (1.8 + 3.8) / 2, 0.0], [2.0 - 0.3, 0.0, 0.0]])
  np.testing.assert_allclose(new, expected, rtol=1e-6)


def test_q_update_is_independent_of_env_order():
  rng = np.random.default_rng(0)
  q = jnp.asarray(rng.normal(size=(4, 3)), jnp.float32)
  s, a = rng.integers(0, 4, 32), rng.integers(0, 3, 32)
  delta = rng.normal(size=32).astype(np.float32)
  mask = rng.random(32) > 0.3
  perm = rng.permutation(32)
  one = tabular.apply_updates(q, s, a, delta, mask, 0.1)
  two = tabular.apply_updates(q, s[perm], a[perm], delta[perm], mask[perm], 0.1)
  np.testing.assert_allclose(one, two, rtol=1e-5)


def test_boltzmann_probabilities_follow_eq_2():
  q_row = jnp.array([0.1, 0.3, -0.2])
  p = tabular.boltzmann_probs(q_row, 0.2)
  e = np.exp(np.array([0.1, 0.3, -0.2]) / 0.2)
  np.testing.assert_allclose(p, e / e.sum(), rtol=1e-6)
  import jax
  samples = tabular.select_actions(jax.random.PRNGKey(0), jnp.tile(q_row, (20000, 1)), 0.2)
  np.testing.assert_allclose(np.bincount(samples, minlength=3) / 20000, p, atol=0.015)


def test_discretization_bin_edges():
  st = spec.StateSpec(rangefinders=(0, 2))  # horizontal, 30 deg down
  ranges = np.full((8, 12), np.inf)
  ranges[:, 0] = [0.29, 0.3, 0.59, 0.6, 0.99, 1.0, np.inf, 0.0]
  ranges[:, 2] = [0.99, 1.0, 0.5, 2.0, 0.1, np.inf, 0.2, 5.0]
  roll = np.array([-90, -70, -69.9, -10, 9.9, 10, 70, 90.0])
  digits = np.asarray(st.digits(jnp.asarray(ranges), jnp.asarray(roll), jnp.zeros(8),
                                jnp.array([0, 1, 0, 1, 0, 1, 0, 1])))
  np.testing.assert_array_equal(digits[:, 0], [0, 1, 1, 2, 2, 3, 3, 0])
  np.testing.assert_array_equal(digits[:, 1], [0, 1, 0, 1, 0, 1, 0, 1])
  np.testing.assert_array_equal(digits[:, 2], [0, 1, 1, 4, 4, 5, 8, 8])  # Edges go up.
  np.testing.assert_array_equal(digits[:, 3], [4] * 8)  # pitch 0 is the middle bin.
  np.testing.assert_array_equal(digits[:, 4], [0, 1, 0, 1, 0, 1, 0, 1])


def test_mixed_radix_index_is_a_bijection():
  st = spec.TINY
  assert st.radices == (4, 2, 9, 9, 2)
  all_digits = np.array(list(itertools.product(*[range(r) for r in st.radices])))
  weights = np.cumprod((st.radices[1:] + (1,))[::-1])[::-1]
  index = all_digits @ weights
  assert sorted(index) == list(range(st.n_states))
  # And `index` of representative measurements equals the digit arithmetic.
  ranges = np.full((1, 12), np.inf)
  ranges[0, 0], ranges[0, 2] = 0.45, 0.5  # digits 1, 0
  i = st.index(jnp.asarray(ranges), jnp.array([25.0]), jnp.array([-45.0]), jnp.array([True]))
  assert int(i[0]) == ((((1 * 2 + 0) * 9 + 5) * 9 + 2) * 2 + 1)


def test_paper_spec_size():
  st = spec.StateSpec()
  assert st.n_states == 4**4 * 2**8 * 9 * 9 * 2
  assert spec.N_ACTIONS == 25


def test_action_angles_cover_the_25_pairs():
  front, rear = spec.action_angles(jnp.arange(25))
  pairs = set(zip(np.asarray(front).tolist(), np.asarray(rear).tolist()))
  assert len(pairs) == 25 and (40.0, -40.0) in pairs
  assert spec.action_of(40.0, -40.0) == 4


CFG = reward.RewardConfig()


def _terms(progress=0.3, roll=0.0, pitch=0.0, yaw=0.0, move=0.0, adv=0.0):
  terms = reward.terms(CFG, progress, roll, pitch, yaw, move, adv)
  return {k: round(float(v), 6) for k, v in terms.items()}


def test_each_reward_term_is_triggered():
  calm = _terms()
  assert calm == {"distance": 0.05, "roll": 0.0, "pitch": 0.0, "yaw": 0.05,
                  "pitch_change_move": 0.0, "pitch_change_advance": 0.0}
  assert _terms(progress=0.0)["distance"] == -10.0
  assert _terms(progress=-0.2)["distance"] == -10.0
  assert _terms(roll=46.0)["roll"] == -10.0 and _terms(roll=-44.0)["roll"] == 0.0
  assert _terms(pitch=-69.0)["pitch"] == -10.0 and _terms(pitch=67.0)["pitch"] == 0.0
  assert _terms(yaw=3.0)["yaw"] == -0.05 and _terms(yaw=359.0)["yaw"] == 0.05
  assert [_terms(move=m)["pitch_change_move"] for m in (9.9, 10, 19.9, 20, 29.9, 30, -45)] == \
      [0.0, -1.0, -1.0, -5.0, -5.0, -10.0, -10.0]
  assert _terms(adv=-25.0)["pitch_change_advance"] == -5.0
  assert float(reward.total(CFG, 0.0, 50.0, 0.0, 5.0, 12.0, 31.0)) == pytest.approx(
      -10 - 10 - 0.05 - 1 - 10)


def test_sequential_duplicates_move_q_as_that_many_updates_in_a_row():
  q = jnp.zeros((2, 2))
  s, a = jnp.array([0, 0, 0, 1]), jnp.array([1, 1, 1, 0])
  delta = jnp.array([1.0, 2.0, 3.0, 4.0])
  mask = jnp.ones(4, bool)
  new = tabular.apply_updates(q, s, a, delta, mask, 0.1, duplicates="sequential")
  # Three envs share (0, 1): rate 1 - 0.9^3 = 0.271 times their mean TD error 2.0.
  np.testing.assert_allclose(new, [[0.0, 0.271 * 2.0], [0.1 * 4.0, 0.0]], rtol=1e-5)
  # Repeating one transition thrice in a row gives the same: Q -> Q + a(r - Q), thrice.
  x = 0.0
  for _ in range(3):
    x += 0.1 * (2.0 - x)
  np.testing.assert_allclose(float(new[0, 1]), x, rtol=1e-5)


def test_schedules_anneal_linearly_and_epsilon_floors_exploration():
  import jax
  cfg = tabular.QConfig(temperature=1.0, temperature_end=0.2, alpha_end=0.0,
                        anneal_episodes=100)
  assert float(cfg.annealed(1.0, 0.2, 50)) == pytest.approx(0.6)
  assert float(cfg.annealed(1.0, 0.2, 500)) == pytest.approx(0.2)
  assert tabular.QConfig().annealed(0.1, None, 500) == 0.1  # The paper: constant.
  # alpha annealed to 0 at 100 episodes: the table no longer moves.
  q = jnp.zeros((1, 2))
  args = (q, jnp.array([0]), jnp.array([0]), jnp.array([1.0]), jnp.array([0]),
          jnp.array([True]), jnp.array([True]))
  assert float(tabular.learn(cfg, *args, episodes=100)[0, 0]) == 0.0
  assert float(tabular.learn(cfg, *args, episodes=0)[0, 0]) == pytest.approx(0.1)
  # A table with one dominant action: Boltzmann at T 0.2 never leaves it, epsilon 0.5 half the
  # time (a uniform draw over 25 actions lands on it 1/25 of those).
  rows = jnp.zeros((1, 25)).at[0, 3].set(100.0)
  s = jnp.zeros(4000, jnp.int32)
  greedyish = tabular.act(tabular.QConfig(), rows, s, jax.random.PRNGKey(0), 0)
  assert np.all(np.asarray(greedyish) == 3)
  eps = tabular.act(tabular.QConfig(epsilon=0.5), rows, s, jax.random.PRNGKey(0), 0)
  assert np.mean(np.asarray(eps) != 3) == pytest.approx(0.5 * 24 / 25, abs=0.03)


def _transition(s_next, r, terminal, mask):
  """A task transition closing in states `s_next` (n,) with rewards `r` where `mask`."""
  n = s_next.shape[0]
  no = jnp.zeros(n, bool)
  obs = task.Observation(jnp.zeros((n, 12)), jnp.zeros(n), jnp.zeros(n), no, jnp.zeros((n, 4)),
                         s_next, jnp.zeros((n, 2)))
  return task.Transition(mask, mask, no, obs, r, terminal, terminal, no, no, no)


def test_transfer_is_eq_7():
  agent = agents.make()
  train = train_tick.init_train_state(task.EnvConfig(state=spec.TINY), agent,
                                      jax.random.PRNGKey(0))
  train = train_tick.with_table(agent, train, jnp.ones((spec.TINY.n_states, 25)))
  q_s = jnp.full((spec.TINY.n_states, 25), 4.0)
  np.testing.assert_allclose(agent.table(train_tick.transfer(agent, train, q_s, 0.5).agent), 3.0)


def test_expected_sarsa_bootstraps_on_the_exploring_policys_mean():
  # One transition s=0, a=0 -> s'=1 with Q(1, .) = [1, 0]: Q-learning bootstraps on 1;
  # expected SARSA at T 1 on sum pi Q = e / (e + 1) = 0.7311; with an epsilon floor of 0.5,
  # pi = 0.5 * [0.7311, 0.2689] + 0.25 = [0.6155, 0.3845], so 0.6155. Both agents through the
  # agent protocol, as the trainer's tick calls them.
  q = jnp.array([[0.2, 0.0], [1.0, 0.0]])
  s, a, s_next = jnp.array([0]), jnp.array([0]), jnp.array([1])
  r, terminal, mask = jnp.array([0.5]), jnp.array([False]), jnp.array([True])
  e = np.e / (np.e + 1)
  for agent, value in [(agents.make("q-learning"), 1.0),
                       (agents.make("expected-sarsa", tabular.QConfig(temperature=1.0)), e),
                       (agents.make("expected-sarsa",
                                    tabular.QConfig(temperature=1.0, epsilon=0.5)),
                        0.5 * e + 0.25)]:
    state = agent.with_table(agent.init(jax.random.PRNGKey(0), 2, 2), q)
    new = agent.table(agent.learn(state, s, a, _transition(s_next, r, terminal, mask),
                                  jnp.array(0)))
    # Q(0, 0) += alpha (r + gamma V(s') - Q(0, 0)), alpha 0.1, gamma 0.9.
    np.testing.assert_allclose(new[0, 0], 0.2 + 0.1 * (0.5 + 0.9 * value - 0.2), rtol=1e-5)
    np.testing.assert_array_equal(new[1], q[1])  # Only the visited pair moves.
  # A terminal transition bootstraps on nothing under either target.
  for name in ("q-learning", "expected-sarsa"):
    agent = agents.make(name)
    state = agent.with_table(agent.init(jax.random.PRNGKey(0), 2, 2), q)
    tr = _transition(s_next, r, jnp.array([True]), mask)
    new = agent.table(agent.learn(state, s, a, tr, jnp.array(0)))
    np.testing.assert_allclose(new[0, 0], 0.2 + 0.1 * (0.5 - 0.2), rtol=1e-6)


def test_a_count_bonus_draws_untried_poses_and_fades_with_visits():
  """eq. 2 on Q + c / sqrt(1 + N(s, a)): an untried pose is drawn as if its Q were c higher,
  one tried 99 times as if 0.1 c higher; greedy choices and the learned Q ignore it."""
  agent = agents.make("q-learning", tabular.QConfig(temperature=1.0, count_bonus=2.0))
  state = agent.init(jax.random.PRNGKey(0), 1, 2)
  assert state.counts.shape == (1, 2)
  assert agents.make().init(jax.random.PRNGKey(0), 1, 2).counts is None  # No bonus: no leaf.
  s = jnp.zeros(20000, jnp.int32)
  obs = _transition(s, jnp.zeros(20000), jnp.zeros(20000, bool), jnp.ones(20000, bool)).obs
  q = jnp.array([[1.0, 0.0]])
  state = agent.with_table(state, q)._replace(counts=jnp.array([[0.0, 0.0]]))
  share = lambda st: float(np.mean(np.asarray(agent.act(st, obs, jax.random.PRNGKey(1), 0))))
  # Equal bonuses (no visits): action 1's share is 1 / (1 + e) at T 1.
  assert share(state) == pytest.approx(1 / (1 + np.e), abs=0.01)
  # Action 0 tried 99 times: its bonus 2 / 10, action 1's 2; logits 1.2 and 2.
  tried = state._replace(counts=jnp.array([[99.0, 0.0]]))
  assert share(tried) == pytest.approx(np.exp(2) / (np.exp(2) + np.exp(1.2)), abs=0.01)
  assert np.all(np.asarray(agent.act(tried, obs, jax.random.PRNGKey(1), 0, True)) == 0)
  # Learning counts each learned transition once per (s, a); the update is eq. 1's alone.
  n = 3
  tr = _transition(jnp.zeros(n, jnp.int32), jnp.array([1.0, 1.0, 1.0]), jnp.ones(n, bool),
                   jnp.array([True, True, False]))
  new = agent.learn(state, jnp.zeros(n, jnp.int32), jnp.array([1, 1, 0]), tr, jnp.array(0))
  np.testing.assert_array_equal(new.counts, [[0.0, 2.0]])
  np.testing.assert_allclose(new.q, [[1.0, 0.1]], rtol=1e-6)  # alpha (1 - 0), averaged.
