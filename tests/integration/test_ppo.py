"""PPO beside the table: its advantages by hand, that it learns, that its export acts as it
does, exact resume, what it refuses, and eval / drive / Gym running its policy file."""

import argparse
import json
import shutil
from pathlib import Path

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_flipper import drive, export, train
from mjx_flipper import eval as eval_lib
from mjx_flipper.agents import network, ppo
from mjx_flipper.core import spec, task
from mjx_flipper.evaluation import paper, policy
from mjx_flipper.io import errors
from mjx_flipper.training import checkpoint, flags, policy_files

N_ACT = spec.N_ACTIONS


def _obs(n, key=0):
  """n observations: ranges 0.1-3 m with misses, attitudes and flippers in range."""
  rng = np.random.default_rng(key)
  ranges = rng.uniform(0.1, 3.0, (n, 12)).astype(np.float32)
  ranges[:, 0] = np.inf
  return task.Observation(jnp.asarray(ranges), jnp.asarray(rng.uniform(-30, 30, n), jnp.float32),
                          jnp.asarray(rng.uniform(-40, 40, n), jnp.float32),
                          jnp.asarray(rng.random(n) < 0.5),
                          jnp.asarray(rng.uniform(-40, 40, (n, 4)), jnp.float32),
                          jnp.zeros(n, jnp.int32),
                          jnp.asarray(rng.uniform(-60, 60, (n, 2)), jnp.float32))


def _transition(obs, reward, learn=True, terminal=False, done=False):
  n = obs.index.shape[0]
  full = lambda v, t=bool: jnp.full((n,), v, t)
  return task.Transition(full(True), full(learn), full(False), obs,
                         jnp.asarray(reward, jnp.float32), full(terminal), full(done),
                         full(False), full(False), full(False))


def test_advantages_are_gae_along_each_envs_row_by_hand():
  agent = ppo.PPO(ppo.PPOConfig(horizon=3))
  st = agent.init(jax.random.PRNGKey(0), 1, N_ACT, n_envs=2)
  # A critic that reads 0.5 everywhere: zero weights, last bias 0.5.
  critic = [(jnp.zeros_like(w), jnp.zeros_like(b)) for w, b in st.critic]
  critic[-1] = (critic[-1][0], jnp.full((1,), 0.5))
  b = st.buffer._replace(
      reward=jnp.array([[1.0, 2.0, 3.0], [1.0, 1.0, 0.0]]),
      terminal=jnp.array([[False, False, True], [False, False, False]]),
      done=jnp.array([[False, False, True], [True, False, False]]),  # env 1: time limit at 0
      count=jnp.array([3, 2], jnp.int32))
  adv, ret, valid = agent._advantages(st._replace(critic=critic, buffer=b))
  g, gl = 0.9, 0.9 * 0.95
  d = [1 + g * 0.5 - 0.5, 2 + g * 0.5 - 0.5, 3 - 0.5]
  a1 = d[1] + gl * d[2]
  np.testing.assert_allclose(adv[0], [d[0] + gl * a1, a1, d[2]], rtol=1e-6)
  # Env 1: the episode ended at 0 (bootstrapped, not carried on); entry 2 is empty.
  np.testing.assert_allclose(adv[1], [0.95, 0.95, 0.0], rtol=1e-6)
  np.testing.assert_allclose(ret[0], np.asarray(adv[0]) + 0.5, rtol=1e-6)
  assert valid.tolist() == [[True, True, True], [True, True, False]]


def _bandit(updates=12, n=16, gyro_inputs=False, **config):
  """PPO on a one-state bandit: action 7 pays 1, the others 0. Returns (agent, states)."""
  agent = ppo.PPO(ppo.PPOConfig(horizon=4, learning_rate=3e-3, gyro_inputs=gyro_inputs,
                                **config))
  st = agent.init(jax.random.PRNGKey(0), 1, N_ACT, n_envs=n)
  obs = _obs(n)
  learn = jax.jit(agent.learn)
  act = jax.jit(agent.act, static_argnums=4)
  key = jax.random.PRNGKey(1)
  a = jnp.zeros(n, jnp.int32)
  st = learn(st, None, a, _transition(obs, jnp.zeros(n), learn=False), 0)  # The first decision.
  history = [st]
  for i in range(updates * 4):
    key, k = jax.random.split(key)
    a = act(st, obs, k, 0, False)
    st = learn(st, None, a, _transition(obs, (a == 7).astype(jnp.float32), done=True), 0)
    history.append(st)
  return agent, obs, history


def test_ppo_learns_the_paying_action_of_a_bandit():
  agent, obs, history = _bandit()
  x = ppo.features(obs, width=agent.config.n_features)
  probs = lambda st: jax.nn.softmax(agent._logits(st, st.actor, x))
  p7 = lambda st: float(jnp.mean(probs(st)[:, 7]))
  assert int(history[-1].updates) == 12
  assert p7(history[0]) < 0.06  # Near uniform at the start (1/25).
  assert p7(history[-1]) > 0.5
  assert float(history[-1].norm_count) == 12 * 4 * 16  # Every closed transition seen once.


def test_more_minibatches_than_transitions_take_one_transition_each():
  # 4 envs x horizon 4 = 16 transitions per update; 64 minibatches asked: 16 steps of one.
  agent, obs, history = _bandit(updates=4, n=4, minibatches=64, epochs=2)
  x = ppo.features(obs, width=agent.config.n_features)
  p7 = float(jnp.mean(jax.nn.softmax(agent._logits(history[-1], history[-1].actor, x))[:, 7]))
  assert int(history[-1].updates) == 4
  assert np.isfinite(p7) and p7 > 1 / N_ACT  # 128 single-transition steps moved it to 7.


def test_the_update_size_flags_set_the_config_and_refuse_zero():
  parser = argparse.ArgumentParser()
  flags.add_variant_flags(parser)
  args = parser.parse_args(["--algorithm", "ppo", "--epochs", "2", "--minibatches", "32"])
  agent = flags.variant_config(args, task.EnvConfig())[1]
  assert (agent.config.epochs, agent.config.minibatches) == (2, 32)
  for bad in (["--minibatches", "0"], ["--epochs", "101"]):
    with pytest.raises(SystemExit):
      parser.parse_args(bad)
  args = parser.parse_args(["--epochs", "2"])  # The table has no epochs.
  with pytest.raises(errors.InputError, match="--epochs is not a setting"):
    flags.variant_config(args, task.EnvConfig())


@pytest.mark.parametrize("gyro_inputs", [False, True])
def test_the_exported_network_acts_as_the_training_policy(gyro_inputs):
  agent, obs, history = _bandit(updates=3, gyro_inputs=gyro_inputs)
  st = history[-1]
  assert float(st.norm_count) > 0  # The normalizer is part of what is exported.
  net = policy.Network.from_arrays(agent.export(st), spec.TINY)
  assert net.mean.shape == (21 if gyro_inputs else 19,)
  obs = _obs(32, key=5)
  greedy = np.asarray(agent.act(st, obs, jax.random.PRNGKey(0), 0, True))
  x = ppo.features(obs, width=agent.config.n_features)
  for i in range(32):
    one = task.Observation(*(np.asarray(v)[i] for v in obs))
    scores = net.scores(one)
    assert int(np.argmax(scores)) == greedy[i]
    np.testing.assert_allclose(scores, agent._logits(st, st.actor, x)[i],
                               rtol=1e-4, atol=1e-5)


def _train(run_main, *args):
  rc, out, err = run_main(train.main, "--backend", "cpu", "--state-spec", "tiny", "--schedule",
                          "mixed", "--num-envs", "4", "--no-progress", *args)
  return rc, out, err


@pytest.fixture(scope="module")
def ppo_run(tmp_path_factory):
  """A PPO run of 240 ticks (24 s of driving, an update or two) on 4 C MuJoCo worlds, and its
  exported policy file."""
  import contextlib
  import io
  root = tmp_path_factory.mktemp("ppo")
  run, npz = root / "run", root / "policy.npz"
  with contextlib.redirect_stdout(io.StringIO()):
    assert train.main(["--backend", "cpu", "--state-spec", "tiny", "--schedule", "mixed",
                       "--num-envs", "4", "--no-progress", "--algorithm", "ppo", "--steps",
                       "240", "--seed", "3", "--heldout-every", "4", "--heldout-stairs", "1",
                       "--heldout-share", "1", "--out", str(run)]) == 0
    assert export.main(["--checkpoint", str(run), "--out", str(npz)]) == 0
  return run, npz


@pytest.mark.slow
def test_a_ppo_run_resumed_equals_an_uninterrupted_one(ppo_run, tmp_path, run_main):
  straight, _ = ppo_run
  split = tmp_path / "split"
  assert _train(run_main, "--algorithm", "ppo", "--steps", "120", "--seed", "3",
                "--out", split)[0] == 0
  rc, _, err = run_main(train.main, "--resume", split, "--steps", "240", "--no-progress")
  assert rc == 0, err
  a, b = checkpoint.restore(straight)[0].agent, checkpoint.restore(split)[0].agent
  assert int(a.updates) >= 1  # An update happened, before or after the cut.
  for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
    np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
  assert (straight / "episodes.csv").read_text() == (split / "episodes.csv").read_text()


@pytest.mark.slow
def test_tables_and_networks_refuse_each_others_places(ppo_run, tmp_path, run_main,
                                                        monkeypatch):
  run, npz = ppo_run
  table_run = tmp_path / "table"
  assert _train(run_main, "--steps", "10", "--out", table_run)[0] == 0
  cases = [
      ((train.main, "--resume", table_run, "--algorithm", "ppo"), "has algorithm 'q-learning'"),
      ((train.main, "--resume", run, "--algorithm", "q-learning"), "has algorithm 'ppo'"),
      ((train.main, "--backend", "cpu", "--state-spec", "tiny", "--init-from", run, "--out",
        tmp_path / "t"), "holds a network policy, not a Q-table"),
      ((train.main, "--backend", "cpu", "--algorithm", "ppo", "--init-from", table_run,
        "--out", tmp_path / "u"), "has no table to start"),
      ((train.main, "--backend", "cpu", "--algorithm", "ppo", "--population", "2",
        "--out", tmp_path / "v"), "a population needs a table agent"),
  ]
  for argv, words in cases:
    rc, _, err = run_main(*argv)
    assert rc != 0 and words in err, (argv, err)
    assert len(err.strip().splitlines()) == 1, err
  with pytest.raises(checkpoint.CheckpointError, match="holds a network policy, not a Q-table"):
    policy_files.load_table(npz)
  # A checkpoint whose network has other inputs than its config.json says is refused.
  older = tmp_path / "older"
  shutil.copytree(run, older)
  monkeypatch.setattr(ppo.PPOConfig, "n_features", property(lambda c: network.N_FEATURES))
  rc, _, err = run_main(train.main, "--resume", older, "--steps", "480", "--no-progress")
  assert rc != 0 and "another layout" in err and "this agent keeps (21," in err, err
  assert len(err.strip().splitlines()) == 1, err
  assert (older / "episodes.csv").read_text() == (run / "episodes.csv").read_text()
  with pytest.raises(checkpoint.CheckpointError, match="needs a network"):
    policy_files.load_policy(table_run, kind="network")
  assert not (tmp_path / "t").exists() and not (tmp_path / "u").exists()


@pytest.mark.slow
def test_eval_drive_and_the_gym_env_run_a_ppo_policy_file(ppo_run, tmp_path, run_main):
  run, npz = ppo_run
  assert npz.stat().st_size < 1_000_000
  probes = (run / "heldout.csv").read_text().splitlines()[1:]  # The network's learning curve.
  assert probes and all(0.0 <= float(r.split(",")[1]) <= 1.0 for r in probes)
  pol = policy_files.load_policy(npz)
  assert pol.kind == "network" and pol.state_spec == spec.TINY
  from_run = policy_files.load_policy(run)
  obs = task.Observation(*(np.asarray(x)[0] for x in _obs(1)))
  np.testing.assert_allclose(pol.scores(obs), from_run.scores(obs), rtol=1e-6)
  r = paper.run_cell("single-step", "climb", "auto", 0, pol)
  assert r["decisions"] >= 1 and r["time"] > 0
  x = {}
  for seconds in (0.2, 3.0):
    ctl = policy.Controller(pol)
    cs, _ = drive.run_script(drive.terrain("single-step"),
                             drive.parse_script(f"forward {seconds}s"), ctl)
    x[seconds] = cs.measurement().pos[0]
  assert x[3.0] - x[0.2] > 0.3 and ctl.decisions  # Driven forward, the network's flippers.
  rc, out, err = run_main(eval_lib.main, "--checkpoint", npz, "--envs", "single-step",
                          "--directions", "climb", "--seeds", "1", "--out", tmp_path / "e")
  assert rc == 0, err
  env = gym.make("FlipperStairs-v0", policy=str(npz), terrain="single-step")
  o, _ = env.reset(seed=0)
  for _ in range(3):
    a = env.unwrapped.policy(o)
    assert 0 <= a < N_ACT
    o, _, term, trunc, _ = env.step(a)
    if term or trunc:
      break
  env.close()


def test_a_damaged_network_file_is_refused_in_one_line(tmp_path, run_main):
  agent = ppo.PPO()
  st = agent.init(jax.random.PRNGKey(0), 1, N_ACT, n_envs=1)
  robot = json_robot()
  good = policy.Network.from_arrays(agent.export(st), spec.TINY)
  policy.save(good, tmp_path / "good.npz", robot)
  assert policy_files.load_policy(tmp_path / "good.npz").kind == "network"
  nan = good.arrays()
  nan["w0"] = nan["w0"].copy()
  nan["w0"][0, 0] = np.nan
  short = {k: v for k, v in good.arrays().items() if k != "w2"}  # Stops at 64 outputs.
  for name, arrays, words in [("nan", nan, "NaN"),
                              ("short", short, "does not map 21 or 19 features"),
                              ("none", {"mean": good.mean}, "not a network policy")]:
    path = tmp_path / f"{name}.npz"
    with open(path, "wb") as f:
      np.savez(f, kind="network", spec=json.dumps(spec.TINY.to_dict()), robot=json.dumps(robot),
               **arrays)
    with pytest.raises(checkpoint.CheckpointError, match=words):
      policy_files.load_policy(path)
    rc, _, err = run_main(eval_lib.main, "--checkpoint", path, "--envs", "single-step",
                          "--out", tmp_path / f"e_{name}")
    assert rc == 2 and words in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / f"e_{name}").exists()


def json_robot():
  import dataclasses

  from mjx_flipper.core import world
  return json.loads(json.dumps(dataclasses.asdict(world.DEFAULT_ROBOT)))


def test_a_network_exported_before_the_gyro_rates_still_runs():
  """Networks of 19 inputs (no roll / pitch rates) act on the first 19 features, as trained."""
  obs = task.Observation(*(np.asarray(x)[0] for x in _obs(1)))
  full = network.features(obs, np)
  assert full.shape == (network.N_FEATURES,)
  np.testing.assert_array_equal(network.features(obs, np, network.N_FEATURES_NO_RATES),
                                full[:network.N_FEATURES_NO_RATES])
  np.testing.assert_allclose(full[network.N_FEATURES_NO_RATES:], np.asarray(obs.rates) / 90.0)
  old = Path(__file__).parents[2] / "experiments/results/2026-12-24_ppo/cpu/tables/ppo_s0.npz"
  pol = policy_files.load_policy(old)
  assert pol.kind == "network" and pol.mean.shape == (network.N_FEATURES_NO_RATES,)
  x = network.normalized(full[:network.N_FEATURES_NO_RATES], pol.mean, pol.var, np)
  np.testing.assert_allclose(pol.scores(obs), network.forward(pol.layers, x, np), rtol=1e-6)
  assert np.all(np.isfinite(pol.scores(obs)))
