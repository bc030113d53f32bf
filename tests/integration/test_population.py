"""A population of tables in one run (`train --population K`): each member learns from its own
share of the worlds only, the member best on the validation stream is deployed, the three
stair streams stay apart, a resume is exact, and bad settings are refused in one line."""

import csv
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_flipper import agents
from mjx_flipper.agents import population, tabular
from mjx_flipper.core import randomize, spec, task
from mjx_flipper.evaluation import heldout
from mjx_flipper.training import checkpoint, policy_files, training_run


def test_each_member_learns_only_from_its_own_worlds():
  pop = population.Population(tabular.QLearning(), 2)
  state = pop.init(jax.random.PRNGKey(0), 3, 4)
  np.testing.assert_array_equal(pop.member_of(4), [0, 0, 1, 1])
  obs = task.Observation(**{f: None for f in task.Observation._fields})._replace(
      index=jnp.array([1, 2, 0, 0]))
  tr = task.Transition(**{f: None for f in task.Transition._fields})._replace(
      obs=obs, reward=jnp.array([1.0, 0.0, 2.0, 1.0]), terminal=jnp.ones(4, bool),
      learn=jnp.array([True, False, True, True]))
  s, a = jnp.array([0, 0, 0, 0]), jnp.array([3, 3, 3, 1])
  state = pop.learn(state, s, a, tr, jnp.int32(0))
  q = np.asarray(pop.tables(state))
  want = np.zeros((2, 3, 4))
  want[0, 0, 3] = 0.1 * 1.0  # Env 0 (member 0): alpha * (r - 0), terminal.
  want[1, 0, 3] = 0.1 * 2.0  # Env 2 (member 1); env 1 does not learn this tick.
  want[1, 0, 1] = 0.1 * 1.0  # Env 3 (member 1), another action.
  np.testing.assert_allclose(q, want, rtol=1e-6)
  # Acting reads each world's own member's row: both prefer action 3 in state 0.
  greedy = pop.act(state, obs._replace(index=jnp.array([0, 0, 0, 0])), jax.random.PRNGKey(1),
                   jnp.int32(0), greedy=True)
  np.testing.assert_array_equal(greedy, [3, 3, 3, 3])
  np.testing.assert_allclose(np.asarray(pop.table(pop.with_deployed(state, 1))), want[1])


def test_each_member_explores_at_its_own_temperature():
  pop = population.Population(tabular.QLearning(), 2, temperatures=(0.01, 100.0))
  state = pop.init(jax.random.PRNGKey(0), 1, spec.N_ACTIONS)
  q = np.zeros((2, 1, spec.N_ACTIONS), np.float32)
  q[:, 0, 3] = 1.0  # Both members rate action 3 best by a gap of 1.
  state = pop.with_tables(state, q)
  assert pop.member_temperatures(state) == pytest.approx([0.01, 100.0])
  obs = task.Observation(**{f: None for f in task.Observation._fields})._replace(
      index=jnp.zeros(400, jnp.int32))
  a = np.asarray(pop.act(state, obs, jax.random.PRNGKey(1), jnp.int32(0)))
  cold, hot = a[:200], a[200:]
  assert (cold == 3).all()  # exp(-1 / 0.01): never another action.
  # At T 100 eq. 2 is near uniform: action 3 about 1 in 25, and nearly every action drawn.
  assert (hot == 3).mean() < 0.15 and len(set(hot)) >= 20
  with pytest.raises(ValueError, match="needs 2 positive temperatures"):
    population.Population(tabular.QLearning(), 2, temperatures=(0.2,))


def test_population_based_training_restarts_the_worst_from_the_best():
  pop = population.Population(tabular.QLearning(), 4, temperatures=(0.2, 0.4, 0.2, 0.2))
  state = pop.init(jax.random.PRNGKey(0), 2, spec.N_ACTIONS)
  tables = np.arange(4 * 2 * spec.N_ACTIONS, dtype=np.float32).reshape(4, 2, spec.N_ACTIONS)
  state = pop.exploit(pop.with_tables(state, tables), [0.5, 0.9, 0.1, 0.7])
  got = np.asarray(pop.tables(state))
  # The worst quarter (member 2) takes member 1's table and T 0.4 * 0.8; the rest keep theirs.
  np.testing.assert_array_equal(got[2], tables[1])
  for k in (0, 1, 3):
    np.testing.assert_array_equal(got[k], tables[k])
  assert pop.member_temperatures(state) == pytest.approx([0.2, 0.4, 0.32, 0.2])
  assert pop.worst([0.5, 0.5, 0.5, 0.5]) == [3]  # Ties: the higher member counts as worse.


def test_pbt_copies_the_best_members_visit_counts_with_its_table():
  pop = population.Population(tabular.QLearning(tabular.QConfig(count_bonus=1.0)), 4)
  state = pop.init(jax.random.PRNGKey(0), 2, spec.N_ACTIONS)
  counts = np.arange(4 * 2 * spec.N_ACTIONS, dtype=np.float32).reshape(8, spec.N_ACTIONS)
  state = state._replace(members=state.members._replace(counts=jnp.asarray(counts)))
  got = np.asarray(pop.exploit(state, [0.5, 0.9, 0.1, 0.7]).members.counts).reshape(4, 2, -1)
  want = counts.reshape(4, 2, -1)
  np.testing.assert_array_equal(got[2], want[1])  # Member 2 restarts from member 1.
  for k in (0, 1, 3):
    np.testing.assert_array_equal(got[k], want[k])


def test_the_validation_stream_shares_no_stair_with_the_test_suite_or_training():
  validation = heldout.stairs(20, 0, stream=heldout.VALIDATION_STREAM)
  test = heldout.stairs(heldout.TEST_ROWS_KEPT_APART, 0)
  assert len(validation) == 20 * len(heldout.cells()) and not set(validation) & set(test)
  assert validation != heldout.stairs(20, 0)[:len(validation)]
  # Training draws its stairs in JAX from the run's key: none is a validation stair.
  for family in ("steps", "ledges", "building", "random"):
    cfg = task.EnvConfig(terrain=family, schedule="mixed")
    drawn = randomize.sample_stairs(cfg, jax.random.PRNGKey(0), 4096, jnp.int32(0))
    train_rt = {(float(r), float(t)) for r, t in zip(np.asarray(drawn.rise),
                                                     np.asarray(drawn.tread))}
    rows = [(float(np.float32(r.rise)), float(np.float32(r.tread))) for r in validation
            if r.family == family]
    assert rows and not train_rt & set(rows), family


def test_a_population_deploys_the_member_best_on_validation(tmp_path, monkeypatch):
  # Member 1 starts from a table that holds the flippers at 40/-40 everywhere (climbs single
  # steps up to 0.28-0.34 m); member 0 from zeros (40/40 everywhere: climbs 0.07 m). The
  # validation stream's first two steps (0.15 and 0.30 m) tell them apart.
  good = np.zeros((spec.TINY.n_states, spec.N_ACTIONS), np.float32)
  good[:, spec.action_of(40.0, -40.0)] = 1.0
  init = population.Population.init

  def planted(self, key, n_states, n_actions):
    state = init(self, key, n_states, n_actions)
    return self.with_tables(state, np.stack([np.zeros_like(good), good]))

  monkeypatch.setattr(population.Population, "init", planted)
  config = training_run.new_config(terrain="steps", state_spec="tiny", backend="cpu",
                                   num_envs=2, population=2, validation_stairs=2,
                                   schedule="mixed")
  out = tmp_path / "run"
  training_run.start(out, config, training_run.Options(episodes=2, heldout_every=0,
                                                       progress=False))
  rows = list(csv.DictReader((out / "validation.csv").open()))
  shares = {int(r["member"]): float(r["validation_success"]) for r in rows}
  assert shares[1] > shares[0] and {int(r["deployed"]) for r in rows} == {1}
  assert {float(r["temperature"]) for r in rows} == {tabular.QConfig().temperature}
  q, _ = policy_files.load_q_table(out)  # What export, eval, drive and Gym run.
  assert (np.argmax(q, 1) == spec.action_of(40.0, -40.0)).mean() > 0.99
  # Any member can be exported on its own; the default is the deployed one.
  for member in (0, 1):
    res = subprocess.run([sys.executable, "-m", "mjx_flipper.export", "--checkpoint", str(out),
                          "--member", str(member), "--out", str(tmp_path / f"m{member}.npz")],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
  rows_of = lambda f: np.load(tmp_path / f)["rows"]
  assert (np.argmax(rows_of("m1.npz"), 1) == spec.action_of(40.0, -40.0)).mean() > 0.99
  assert (np.argmax(rows_of("m0.npz"), 1) == spec.action_of(40.0, -40.0)).mean() < 0.01
  res = subprocess.run([sys.executable, "-m", "mjx_flipper.export", "--checkpoint", str(out),
                        "--member", "2", "--out", str(tmp_path / "m2.npz")],
                       capture_output=True, text=True, timeout=300)
  assert res.returncode == 2 and "no member 2" in res.stderr
  assert not (tmp_path / "m2.npz").exists()


def test_a_population_with_pbt_restarts_the_worse_member_mid_run(tmp_path, monkeypatch):
  good = np.zeros((spec.TINY.n_states, spec.N_ACTIONS), np.float32)
  good[:, spec.action_of(40.0, -40.0)] = 1.0
  init = population.Population.init

  def planted(self, key, n_states, n_actions):  # Member 1 climbs, member 0 does not.
    state = init(self, key, n_states, n_actions)
    return self.with_tables(state, np.stack([np.zeros_like(good), good]))

  monkeypatch.setattr(population.Population, "init", planted)
  config = training_run.new_config(terrain="steps", state_spec="tiny", backend="cpu",
                                   num_envs=2, population=2, validation_stairs=2,
                                   validate_every=1, pbt=True, schedule="mixed")
  out = tmp_path / "run"
  training_run.start(out, config, training_run.Options(episodes=6, heldout_every=0,
                                                       progress=False))
  rows = list(csv.DictReader((out / "validation.csv").open()))
  first, second = (rows[k:k + 2] for k in (0, 2))  # The first two validations.
  assert first[0]["episode"] != second[0]["episode"]
  assert float(first[0]["validation_success"]) < float(first[1]["validation_success"])
  # Member 0 went on from member 1's table at T 0.2 * 0.8.
  assert [float(r["temperature"]) for r in second] == pytest.approx([0.16, 0.2])
  assert float(second[0]["validation_success"]) == float(second[1]["validation_success"])


def _run(*args):
  return subprocess.run([sys.executable, "-m", "mjx_flipper.train", "--state-spec", "tiny",
                         "--no-progress", "--backend", "cpu", "--terrain", "steps",
                         "--heldout-every", "0", *args],
                        capture_output=True, text=True, timeout=900)


@pytest.mark.slow
@pytest.mark.parametrize("bonus", [(), ("--count-bonus", "1")])
def test_a_resumed_population_equals_an_uninterrupted_one(tmp_path, bonus):
  straight, split = tmp_path / "straight", tmp_path / "split"
  common = ("--num-envs", "4", "--population", "2", "--validation-stairs", "1",
            "--validate-every", "2", "--seed", "3", *bonus)
  assert _run(*common, "--steps", "120", "--out", str(straight)).returncode == 0
  assert _run(*common, "--steps", "60", "--out", str(split)).returncode == 0
  res = _run("--steps", "120", "--resume", str(split))
  assert res.returncode == 0, res.stderr
  a, b = checkpoint.restore(straight)[0], checkpoint.restore(split)[0]
  for x, y in zip(jax.tree.leaves(a.agent), jax.tree.leaves(b.agent)):
    np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
  assert np.asarray(a.agent.members.q).shape == (2 * spec.TINY.n_states, spec.N_ACTIONS)
  if bonus:  # The visit counts resume too, and they count what was learned.
    assert float(np.asarray(a.agent.members.counts).sum()) > 0
  assert (straight / "episodes.csv").read_text() == (split / "episodes.csv").read_text()
  # The split run's log also holds its first call's end-of-run scores; the scores that chose
  # the deployed member (the last ones) are the same.
  last = lambda run: (run / "validation.csv").read_text().splitlines()[-2:]
  assert last(straight) == last(split)
  assert set((straight / "validation.csv").read_text().splitlines()) <= set(
      (split / "validation.csv").read_text().splitlines())


@pytest.mark.parametrize("args, message", [
    (["--population", "0"], "positive integer"),
    (["--population", "5", "--num-envs", "4"], "at least one world per member"),
    (["--population", "2", "--num-envs", "4", "--validation-stream",
      str(heldout.HELDOUT_STREAM)], "held-out test suite's"),
    (["--validation-stairs", "3"], "needs --population 2 or more"),
    (["--member-temperatures", "0.2,1"], "needs --population 2 or more"),
    (["--pbt"], "needs --population 2 or more"),
    (["--population", "2", "--num-envs", "4", "--pbt", "--validate-every", "0"],
     "leaves none"),
    (["--population", "2", "--num-envs", "4", "--member-temperatures", "0.2"],
     "needs 2 positive temperatures"),
    (["--population", "2", "--num-envs", "4", "--member-temperatures", "0.2,-1"],
     "temperature must be in"),
])
def test_bad_population_settings_are_refused_in_one_line(tmp_path, args, message):
  out = tmp_path / "run"
  res = _run(*args, "--episodes", "1", "--out", str(out))
  assert res.returncode == 2 and message in res.stderr, res.stderr
  assert len(res.stderr.strip().splitlines()) == 1 and not out.exists()


def test_a_population_of_a_plug_in_agent_is_refused():
  class Other:
    name = "other"
  with pytest.raises(ValueError, match="needs a table agent"):
    agents.with_population(Other(), 2)
