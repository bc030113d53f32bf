"""Agents and terrain families as plug-ins: one module registers them, and the trainer, the
CLI, config.json and the checkpoints take them without a line changed elsewhere."""

import dataclasses
import json
import os
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest

from mjx_flipper.core import randomize, spec, task, world
from mjx_flipper.training import cpu_backend, trainer
from terrains import families

# A plug-in as a user writes one: a terrain family and an agent that holds one pose and never
# learns (its state a dict, not the table agent's NamedTuple: the trainer must not care).
PLUGIN = textwrap.dedent('''
    import dataclasses
    import jax.numpy as jnp
    from mjx_flipper import agents
    from terrains import families

    families.register("toy-kerbs", families.Family((2, 2), (0.06, 0.06), (0.40, 0.40),
                                                   ("climb",)))
    families.register_mix("toy-mix", {**families.MIX, "toy-kerbs": 0.1})

    @dataclasses.dataclass(frozen=True)
    class HoldConfig:
      action: int = 7

      def describe(self):
        return f"holds action {self.action}"

    @dataclasses.dataclass(frozen=True)
    class Hold:
      config: HoldConfig = HoldConfig()
      name = "hold"

      def init(self, key, n_states, n_actions):
        return {"values": jnp.zeros((n_states, n_actions)).at[:, self.config.action].set(1.0)}

      def act(self, state, obs, key, episodes, greedy=False, shard=None):
        return jnp.full(obs.index.shape, self.config.action, jnp.int32)

      def learn(self, state, s, a, tr, episodes, shard=None):
        return state

      def table(self, state):
        return state["values"]

      def with_table(self, state, q):
        return {"values": q}

    agents.register("hold", Hold, HoldConfig)
''')


def test_a_registered_family_trains_on_the_cpu_backend():
  name = "test-flat-kerbs"
  families.register(name, families.Family((2, 2), (0.05, 0.05), (0.35, 0.35), ("climb",)))
  try:
    assert name in randomize.terrains()
    cfg = task.EnvConfig(state=spec.TINY, terrain=name, schedule="mixed", episode_time=4.0,
                         world=world.WorldConfig(n_boxes=randomize.n_boxes_for(name)))
    backend = cpu_backend.CpuBackend(cfg, 2, threads=2)
    carry, progress = trainer.fit(backend, backend.init(jax.random.PRNGKey(0)), episodes=2,
                                  chunk=20)
    assert progress.episodes >= 2
    stair = carry.env.stair  # The stairs drawn for the next episodes: the family's own.
    np.testing.assert_array_equal(stair.n_steps, 2)
    np.testing.assert_allclose(stair.rise, 0.05, atol=1e-6)
    np.testing.assert_array_equal(stair.direction, task.CLIMB)
  finally:
    families.FAMILIES.pop(name)
  with pytest.raises(ValueError, match="new name"):
    families.register("kerbs", families.FAMILIES["kerbs"])


def test_a_plugin_agent_and_terrain_train_from_the_cli_and_load_back(tmp_path):
  (tmp_path / "toy_plugin.py").write_text(PLUGIN)
  env = {**os.environ, "MJX_FLIPPER_PLUGINS": "toy_plugin",
         "PYTHONPATH": os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")])}
  run = tmp_path / "run"
  r = subprocess.run([sys.executable, "-m", "mjx_flipper.train", "--backend", "cpu",
                      "--terrain", "toy-kerbs", "--algorithm", "hold", "--state-spec", "tiny",
                      "--num-envs", "2", "--episodes", "2", "--heldout-every", "0",
                      "--no-progress", "--out", str(run)],
                     capture_output=True, text=True, env=env, timeout=600)
  assert r.returncode == 0, r.stderr
  config = json.loads((run / "config.json").read_text())
  assert config["agent"]["name"] == "hold" and config["agent"]["config"] == {"action": 7}
  assert config["env"]["terrain"] == "toy-kerbs"
  # Every decision took the held action: the episodes log says the agent, not tabular, acted.
  sys.path.insert(0, str(tmp_path))
  try:
    import toy_plugin  # noqa: F401  Registers, as the CLI's plug-in loader did.

    from mjx_flipper.training import checkpoint, policy_files
    table, st = policy_files.load_q_table(run)
    assert st == spec.TINY and np.all(np.argmax(table, axis=1) == 7)
    train, env_state, _, _ = checkpoint.restore(run)
    assert isinstance(train.agent, dict) and set(train.agent) == {"values"}
    assert np.all(np.asarray(env_state.action)[np.asarray(env_state.action) >= 0] == 7)
    assert families.members("toy-mix") == {**families.MIX, "toy-kerbs": 0.1}
  finally:
    sys.path.remove(str(tmp_path))
    families.FAMILIES.pop("toy-kerbs", None)
    families.MIXES.pop("toy-mix", None)
    from mjx_flipper import agents
    agents.REGISTRY.pop("hold", None)
  # Without the plug-in the run's agent is unknown: a one-line error, not a traceback.
  bad = subprocess.run([sys.executable, "-m", "mjx_flipper.train", "--resume", str(run)],
                       capture_output=True, text=True, timeout=300,
                       env={**os.environ, "MJX_FLIPPER_PLUGINS": ""})
  assert bad.returncode != 0 and "Traceback" not in bad.stderr
  assert "agent.name" in bad.stderr or "toy-kerbs" in bad.stderr, bad.stderr
  # The Gym env knows the plug-in's family and mix, as train does; `import mjx_flipper` is
  # enough to make it.
  gym = subprocess.run([sys.executable, "-c", (
      "import gymnasium, mjx_flipper\n"
      "for t in ('toy-kerbs', 'toy-mix'):\n"
      "  env = gymnasium.make('FlipperStairs-v0', terrain=t); env.reset(seed=0); env.close()\n"
      "print('ok')")], capture_output=True, text=True, timeout=300, env=env)
  assert gym.returncode == 0 and gym.stdout.strip() == "ok", gym.stderr[-800:]
  (tmp_path / "exits_plugin.py").write_text("import sys\nsys.exit(0)\n")
  exits = subprocess.run([sys.executable, "-m", "mjx_flipper.train", "--episodes", "1",
                          "--out", str(tmp_path / "never")], capture_output=True, text=True,
                         timeout=300, env={**env, "MJX_FLIPPER_PLUGINS": "exits_plugin"})
  assert exits.returncode != 0 and "exited while imported" in exits.stderr, exits.stderr
  assert not (tmp_path / "never").exists()
  missing = subprocess.run([sys.executable, "-m", "mjx_flipper.train", "--episodes", "1"],
                           capture_output=True, text=True, timeout=300,
                           env={**os.environ, "MJX_FLIPPER_PLUGINS": "no_such_plugin_here"})
  assert missing.returncode != 0 and "no_such_plugin_here" in missing.stderr
  assert "Traceback" not in missing.stderr


def test_the_cli_agent_flags_build_the_registered_agent():
  from mjx_flipper import agents, train
  from mjx_flipper.training import flags
  args = train.parser().parse_args(["--algorithm", "expected-sarsa", "--alpha", "0.3"])
  cfg, agent = flags.variant_config(args, task.EnvConfig())
  assert agent.name == "expected-sarsa" and agent.config.alpha == 0.3
  assert dataclasses.fields(cfg) and not hasattr(cfg, "q")  # The task holds no agent config.
  assert agents.make().name == agents.DEFAULT == "q-learning"


def test_the_held_out_suite_scores_a_registered_family_in_its_spawned_workers():
  """The suite's workers are spawned processes that import only the built-in families; a
  family registered here (by a plug-in or a script) must reach them, or eval's
  `--heldout-families` of a plug-in's family dies on a KeyError."""
  from mjx_flipper.evaluation import heldout
  name = "test-pool-kerbs"  # One 5 cm step: every raised-front pose climbs it.
  families.register(name, families.Family((1, 1), (0.05, 0.05), (0.30, 0.30), ("climb",)))
  try:
    rows = heldout.stairs(1, seed=0, names=(name,))
    (result,) = heldout.baselines(rows, processes=1)
  finally:
    families.FAMILIES.pop(name)
  assert result["20/0"] and result["40/0"] and result["scripted"]


@pytest.mark.parametrize("family, field", [
    (families.Family((1, 1), (0.1, 0.2), (0.0, 0.0), kind="ramp", slope_deg=(0.0, 10.0)),
     "slope_deg"),  # Run = rise / tan 0.
    (families.Family((1, 1), (0.1, float("inf")), (0.3, 0.3)), "rise"),
    (families.Family((1.0, 2.0), (0.1, 0.2), (0.3, 0.3)), "steps"),
    (families.Family((1, 100_000), (0.1, 0.2), (0.3, 0.3)), "steps"),
    (families.Family((1, 1), (0.1, 0.2), (0.3, 0.3), ("up",)), "directions"),
])
def test_a_family_past_physical_bounds_is_refused_when_registered(family, field):
  with pytest.raises(ValueError, match=f"'bad-family': {field}"):
    families.register("bad-family", family)
  assert "bad-family" not in families.FAMILIES


@pytest.mark.parametrize("name", [3, "", "single-step", "lidar", "heldout", "mix", "kerbs"])
def test_a_plugin_may_not_take_a_name_the_commands_use(name):
  with pytest.raises(ValueError, match="a new name is needed"):
    families.register(name, families.FAMILIES["kerbs"])
  with pytest.raises(ValueError, match="a new name is needed"):
    families.register_mix(name, {"kerbs": 1.0})


def test_mix_weights_none_too_small_to_draw():
  for weights in ({"kerbs": 1e-300, "steps": 1.0}, {"kerbs": 1e308, "steps": 1e308}):
    with pytest.raises(ValueError, match="at least"):
      families.register_mix("far-apart", weights)
  families.register_mix("two-to-one", {"kerbs": 2e-5, "steps": 1e-5})
  try:
    assert families.members("two-to-one") == {"kerbs": 2e-5, "steps": 1e-5}
  finally:
    families.MIXES.pop("two-to-one")


def test_a_plugin_familys_held_out_stairs_do_not_depend_on_what_registered_before():
  from mjx_flipper.evaluation import heldout
  fam = families.Family((2, 2), (0.05, 0.10), (0.35, 0.40), ("climb",))
  families.register("order-b", fam)
  try:
    alone = heldout.stairs(3, names=("order-b",))
    families.register("order-a", fam)
    families.FAMILIES["order-b"] = families.FAMILIES.pop("order-b")  # Now after order-a.
    assert heldout.stairs(3, names=("order-b",)) == alone
    assert heldout.stairs(3, names=("order-a",)) != alone
  finally:
    families.FAMILIES.pop("order-a", None)
    families.FAMILIES.pop("order-b", None)


def test_a_mix_of_huge_weights_draws_every_family():
  import jax

  from mjx_flipper.core import randomize, task
  families.register_mix("huge", {"kerbs": 1e38, "drops": 1e38})
  try:
    cfg = task.EnvConfig(terrain="huge", schedule="mixed")
    drawn = randomize.sample_stairs(cfg, jax.random.PRNGKey(0), 400, 0)
    kerbs = np.asarray(drawn.n_steps) >= 2  # Kerbs have 2-3 steps, drops one.
    assert 0.4 < kerbs.mean() < 0.6
  finally:
    families.MIXES.pop("huge")


# A plug-in agent whose policy is no table: it learns which action pays best and deploys that
# one action, a policy kind of its own (`policy.KINDS`), saved and loaded through the protocol.
OWN_POLICY_PLUGIN = textwrap.dedent('''
    import dataclasses
    import jax
    import jax.numpy as jnp
    import numpy as np
    from mjx_flipper import agents
    from mjx_flipper.evaluation import policy

    @dataclasses.dataclass
    class OnePose:
      action: int
      state_spec: object
      kind = "one-pose"
      temperature = 1.0

      def scores(self, obs):
        return np.eye(25, dtype=np.float32)[self.action]

      def arrays(self):
        return {"action": np.array(self.action)}

      @classmethod
      def from_arrays(cls, arrays, state_spec, where=""):
        if "action" not in arrays or not 0 <= int(arrays["action"]) < 25:
          raise ValueError(f"{where}not a one-pose policy")
        return cls(int(arrays["action"]), state_spec)

    @dataclasses.dataclass(frozen=True)
    class BestPoseConfig:
      rate: float = 0.5

      def describe(self):
        return f"the best-paying pose, rate {self.rate}"

    @dataclasses.dataclass(frozen=True)
    class BestPose:
      config: BestPoseConfig = BestPoseConfig()
      name = "best-pose"
      policy_kind = "one-pose"

      def init(self, key, n_states, n_actions):
        return {"value": jnp.zeros(n_actions)}

      def act(self, state, obs, key, episodes, greedy=False, shard=None):
        n = obs.index.shape[0]
        noise = 0.0 if greedy else jax.random.gumbel(key, (n, 25))
        return jnp.argmax(state["value"] + noise, -1).astype(jnp.int32)

      def learn(self, state, s, a, tr, episodes, shard=None):
        step = jnp.zeros(25).at[a].add(jnp.where(tr.learn, tr.reward - state["value"][a], 0.0))
        return {"value": state["value"] + self.config.rate * step / max(a.shape[0], 1)}

      def export(self, state):
        return {"action": np.array(int(jnp.argmax(state["value"])))}

      def with_envs(self, state, n_envs):
        return state

    policy.KINDS["one-pose"] = OnePose
    agents.register("best-pose", BestPose, BestPoseConfig)
''')


def test_a_plugin_agent_with_its_own_policy_kind_trains_evaluates_exports_drives_and_runs_in_gym(
    tmp_path, run_main, monkeypatch):
  import gymnasium

  from mjx_flipper import agents, drive, export, train
  from mjx_flipper.evaluation import paper, policy
  from mjx_flipper.training import checkpoint, policy_files
  (tmp_path / "own_policy_plugin.py").write_text(OWN_POLICY_PLUGIN)
  monkeypatch.syspath_prepend(str(tmp_path))
  import own_policy_plugin  # noqa: F401  Registers the agent and its policy kind.
  try:
    run, npz = tmp_path / "run", tmp_path / "pose.npz"
    rc, out, err = run_main(train.main, "--backend", "cpu", "--algorithm", "best-pose",
                            "--state-spec", "tiny", "--num-envs", "2", "--episodes", "2",
                            "--heldout-every", "0", "--no-progress", "--out", run)
    assert rc == 0, err
    assert run_main(export.main, "--checkpoint", run, "--out", npz)[0] == 0
    pol = policy_files.load_policy(npz)
    assert pol.kind == "one-pose" and pol.action == policy_files.load_policy(run).action
    r = paper.run_cell("single-step", "climb", "auto", 0, pol)
    assert r["decisions"] >= 1
    ctl = policy.Controller(pol)
    drive.run_script(drive.terrain("single-step"), drive.parse_script("forward 2s"), ctl)
    assert ctl.decisions and {a for _, _, a in ctl.decisions} == {pol.action}
    env = gymnasium.make("FlipperStairs-v0", policy=str(npz), terrain="single-step")
    obs, _ = env.reset(seed=0)
    assert env.unwrapped.policy(obs) == pol.action
    env.close()
  finally:
    agents.REGISTRY.pop("best-pose", None)
    policy.KINDS.pop("one-pose", None)
