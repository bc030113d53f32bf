"""A run's saved files, edited or foreign, are refused as strictly as flags.

Each case edits a copy of one short run and resumes it in-process: one line naming the file
and the field, exit 2, and every file of the run exactly as it was.
"""

import hashlib
import json
import shutil

import pytest

from mjx_flipper import train

TRAIN = ("--backend", "cpu", "--num-envs", "2", "--steps", "10", "--state-spec", "tiny",
         "--no-progress")


def _snapshot(root):
  return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file()
          else "dir" for p in sorted(root.rglob("*"))}


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
  out = tmp_path_factory.mktemp("saved") / "run"
  assert train.main([*TRAIN, "--out", str(out)]) == 0
  return out


@pytest.fixture
def copy(tmp_path, run_dir):
  dst = tmp_path / "run"
  shutil.copytree(run_dir, dst)
  return dst


def _edit(run, path, value):
  cfg = json.loads((run / "config.json").read_text())
  node = cfg
  for k in path[:-1]:
    node = node[k]
  if value is KeyError:
    del node[path[-1]]
  else:
    node[path[-1]] = value
  (run / "config.json").write_text(json.dumps(cfg))


def _refused(run_main, run, *words):
  before = _snapshot(run)
  rc, _, err = run_main(train.main, "--resume", run, "--no-progress")
  lines = [ln for ln in err.splitlines() if ln.strip()]
  assert rc == 2 and len(lines) == 1, err
  for w in words:
    assert w in lines[0], lines[0]
  assert _snapshot(run) == before


@pytest.mark.parametrize("path, value, field", [
    (("num_envs",), KeyError, "num_envs"), (("num_envs",), "abc", "num_envs"),
    (("num_envs",), -5, "num_envs"), (("num_envs",), 0, "num_envs"),
    (("num_envs",), 3, "num_envs"),  # Not the checkpoint's 2 envs.
    (("backend",), "quantum", "backend"), (("seed",), "x", "seed"), (("steps",), -3, "steps"),
    (("env", "terrain"), "mars", "env.terrain"),
    (("env", "schedule"), "sideways", "env.schedule"),
    (("env", "world", "robot", "friction"), "slippery", "env.world.robot.friction"),
    (("env", "world", "robot", "timestep"), 0, "env.world.robot.timestep"),
    (("agent", "config", "alpha"), 5, "agent.config.alpha"),
    (("agent", "config", "temperature"), 0, "temperature"),
    (("agent", "name"), "dqn", "agent.name"), (("agent", "wobble"), 1, "agent.wobble"),
    (("env", "episode_time"), -1, "env.episode_time"),
    (("env", "state", "rangefinders"), [0, 99], "env.state.rangefinders"),
    (("env", "state", "rangefinders"), [0, 2, 1], "state spec"),  # Larger than the table.
    (("env", "learn"), "yes", "env.learn"), (("agent", "config", "wobble"), 1, "agent.config.wobble"),
    # One penalty for three edges: JAX would clamp the index and drop every pitch penalty.
    (("env", "reward", "pitch_change_penalties"), [0.0], "pitch_change_penalties"),
    # Finite but not a robot: MuJoCo would step these into NaN (friction), a hang (the time
    # steps) or an episode that never ends.
    (("env", "world", "robot", "friction"), 1e300, "not a physical value"),
    (("env", "world", "robot", "timestep"), 1e-300, "not a physical value"),
    (("env", "control_dt"), 1e-12, "not a physical value"),
    (("env", "episode_time"), 1e300, "not a physical value"),
    # Inside 1000x of the default yet no robot: each field's own physical range says so.
    (("env", "world", "robot", "friction"), 5.0, "Coulomb friction"),
    (("env", "world", "robot", "timestep"), 0.1, "env.world.robot.timestep"),
    (("env", "world", "robot", "flipper_mass"), 400.0, "env.world.robot.flipper_mass"),
    (("env", "world", "robot", "flipper_range_deg"), [-70.0, 400.0], "flipper_range_deg[1]"),
    (("env", "speed"), 30.0, "env.speed"),
    (("env", "control_dt"), 0.001, "env.control_dt"),  # Shorter than the physics step.
    # Numbers written as strings: the flag would read "8", the code compares it with numbers.
    (("steps",), "8", "expected an integer"), (("checkpoint_every",), "5", "expected an integer"),
    # Fields that contradict each other.
    (("backend",), "mjx", "an mjx run has jax or warp"),
    (("physics_impl",), "jax", "a cpu run has none"),
    (("num_processes",), 2, "num_processes"),
    (("state_spec",), "paper", "another state spec"),
    (("wobble",), 1, "wobble: unknown field"),  # A top-level field nothing reads.
])
def test_an_edited_config_is_refused_naming_the_field(copy, run_main, path, value, field):
  _edit(copy, path, value)
  _refused(run_main, copy, "config.json", field)


def test_a_config_nested_past_pythons_stack_is_one_line(copy, run_main):
  (copy / "config.json").write_text('{"env": ' + '{"a": ' * 100_000 + "1" + "}" * 100_001)
  _refused(run_main, copy, "config.json", "corrupt config")


def test_another_runs_checkpoints_are_refused(copy, tmp_path, run_main):
  other = tmp_path / "other"
  assert train.main([*TRAIN, "--num-envs", "3", "--out", str(other)]) == 0
  shutil.rmtree(copy / "checkpoints")
  shutil.copytree(other / "checkpoints", copy / "checkpoints")
  _refused(run_main, copy, "another run's")


def test_another_runs_checkpoints_of_the_same_shape_are_refused(copy, tmp_path, run_main):
  other = tmp_path / "other"  # The same command: only the run id tells them apart.
  assert train.main([*TRAIN, "--out", str(other)]) == 0
  shutil.rmtree(copy / "checkpoints")
  shutil.copytree(other / "checkpoints", copy / "checkpoints")
  _refused(run_main, copy, "another run's")


def test_a_renamed_or_linked_checkpoint_is_not_read_as_its_name(copy, tmp_path, run_main):
  from mjx_flipper import export
  (newest,) = (copy / "checkpoints").iterdir()  # The short run saved one.
  newest.rename(newest.with_name("99999999"))
  rc, _, err = run_main(export.main, "--checkpoint", copy / "checkpoints" / "99999999",
                        "--out", tmp_path / "p.npz")
  assert rc == 2 and "holds tick" in err and not (tmp_path / "p.npz").exists()
  # A link to another run's checkpoint is never trained on, and stays.
  other = tmp_path / "other"
  assert train.main([*TRAIN, "--out", str(other)]) == 0
  shutil.rmtree(copy / "checkpoints" / "99999999")
  newest.symlink_to(other / "checkpoints" / newest.name)
  _refused(run_main, copy, "is a link")
  assert newest.is_symlink()


@pytest.mark.parametrize("name", ["episodes.csv", "heldout.csv"])
@pytest.mark.parametrize("damage", ["garbage", "directory"])
def test_damaged_logs_are_refused_before_any_training(copy, run_main, name, damage):
  (copy / name).unlink(missing_ok=True)
  if damage == "garbage":
    (copy / name).write_bytes(b"\x89\xff not a csv\n1,2\n")
  else:
    (copy / name).mkdir()
  _refused(run_main, copy, name)


@pytest.mark.parametrize("keep", [1, 0])  # The header and one row; an empty file.
def test_a_cut_episodes_log_is_refused(tmp_path, run_main, keep):
  run = tmp_path / "run"
  assert train.main(["--backend", "cpu", "--num-envs", "2", "--episodes", "3", "--state-spec",
                     "tiny", "--terrain", "steps", "--heldout-every", "0", "--no-progress",
                     "--out", str(run)]) == 0
  log = run / "episodes.csv"
  lines = log.read_text().splitlines(keepends=True)
  assert len(lines) > 2  # The run logged its episodes.
  log.write_text("".join(lines[:keep + 1]) if keep else "")
  _refused(run_main, run, "episodes.csv", "was cut")


def test_checkpoints_that_is_a_file_is_refused(copy, run_main):
  shutil.rmtree(copy / "checkpoints")
  (copy / "checkpoints").write_text("not a dir")
  _refused(run_main, copy, "checkpoints is not a directory")


def test_the_untouched_run_still_resumes(copy, run_main):
  rc, _, err = run_main(train.main, "--resume", copy, "--steps", "20", "--no-progress")
  assert rc == 0, err


@pytest.fixture(scope="module")
def policy(run_dir, tmp_path_factory):
  from mjx_flipper import export
  out = tmp_path_factory.mktemp("policy") / "policy.npz"
  assert export.main(["--checkpoint", str(run_dir), "--out", str(out)]) == 0
  import numpy as np
  with np.load(out) as z:
    return out, {k: z[k] for k in z.files}


@pytest.mark.parametrize("change, message", [
    ({"robot": "[]"}, "bad field robot"), ({"robot": "null"}, "bad field robot"),
    ({"spec": "[1, 2]"}, "bad field spec"), ({"spec": '{"rangefinders": [0, 99]}'}, "spec"),
    ("nan", "NaN"), ("truncated", "not a policy file"),
])
def test_a_damaged_policy_file_is_one_line_in_eval_drive_and_gym(tmp_path, policy, run_main,
                                                               change, message):
  import gymnasium
  import numpy as np

  import mjx_flipper.envs.gym  # noqa: F401  Registers FlipperStairs-v0.
  from mjx_flipper import drive
  from mjx_flipper import eval as eval_cli
  from mjx_flipper.training import checkpoint, policy_files
  good, fields = policy
  bad = tmp_path / "bad.npz"
  if change == "truncated":
    data = good.read_bytes()
    bad.write_bytes(data[: len(data) // 2])
  else:
    fields = dict(fields)
    if change == "nan":
      fields["states"] = np.array([0, 1])
      fields["rows"] = np.full((2, 25), np.nan, np.float32)
    else:
      fields.update({k: np.array(v) for k, v in change.items()})
    np.savez(bad, **fields)
  rc, _, err = run_main(eval_cli.main, "--checkpoint", bad, "--envs", "single-step",
                        "--out", tmp_path / "e")
  assert rc == 2 and message in err and len(err.strip().splitlines()) == 1, err
  rc, _, err = run_main(drive.main, "--checkpoint", bad, "--script", "forward 1s")
  assert rc == 2 and message in err and len(err.strip().splitlines()) == 1, err
  with pytest.raises(checkpoint.CheckpointError, match=message):
    gymnasium.make("FlipperStairs-v0", policy=str(bad))


def test_a_file_given_as_a_run_is_named_itself(run_dir, tmp_path, run_main):
  from mjx_flipper import drive
  from mjx_flipper import eval as eval_cli
  f = run_dir / "episodes.csv"
  for main, args in ((eval_cli.main, ("--envs", "single-step", "--out", tmp_path / "e")),
                     (drive.main, ("--script", "forward 1s")),
                     (train.main, (*TRAIN, "--out", tmp_path / "r"))):
    flag = "--init-from" if main is train.main else "--checkpoint"
    rc, _, err = run_main(main, flag, f, *args)
    assert rc == 2 and f"{f}: a file, not a training run" in err, err
  # Its config.json or one of its checkpoints/<tick> dirs name the run itself.
  from mjx_flipper.training import checkpoint, policy_files
  tick = next(p for p in (run_dir / "checkpoints").iterdir() if p.name.isdigit())
  assert checkpoint.run_dir_of(run_dir / "config.json") == run_dir
  assert checkpoint.run_dir_of(tick) == run_dir


def test_a_config_from_before_the_agent_protocol_still_resumes(copy, run_main):
  """Runs saved before agents were plug-ins kept the table's settings in `env.q` (expected
  SARSA as `target`) and the preset's name in `agent`: they load as today's layout."""
  from mjx_flipper.training import policy_files, run_config
  cfg = json.loads((copy / "config.json").read_text())
  assert cfg.pop("version") == run_config.CONFIG_VERSION  # Version 1 files have none.
  q = cfg.pop("agent")["config"]
  cfg["env"]["q"] = {**q, "target": "expected", "alpha": 0.2}
  cfg["agent"] = "anneal"
  (copy / "config.json").write_text(json.dumps(cfg))
  agent = run_config.agent_from(run_config.read_config(copy))
  assert agent.name == "expected-sarsa" and agent.config.alpha == 0.2
  rc, out, err = run_main(train.main, "--resume", copy, "--steps", "20", "--no-progress")
  assert rc == 0, err
  assert "expected-sarsa, anneal preset" in out


@pytest.mark.parametrize("version", [99, 0, "2", True, 2.0])
def test_a_config_version_this_code_does_not_read_is_one_line(copy, run_main, version):
  from mjx_flipper.training import checkpoint, policy_files, run_config
  cfg = json.loads((copy / "config.json").read_text())
  cfg["version"] = version
  written = json.dumps(cfg)
  (copy / "config.json").write_text(written)
  with pytest.raises(checkpoint.CheckpointError, match="bad field version"):
    run_config.read_config(copy)
  rc, _, err = run_main(train.main, "--resume", copy, "--steps", "20", "--no-progress")
  assert rc == 2 and "bad field version" in err and len(err.strip().splitlines()) == 1
  assert (copy / "config.json").read_text() == written  # Refused, not rewritten.


def test_a_config_of_the_physics_v3_robot_reads_as_v3_and_its_tables_are_refused(tmp_path):
  # Runs trained before physics v4 name the v3 robot's fields: they rebuild that robot (a
  # resume continues the run it was), while eval, drive and Gym, which build today's robot,
  # refuse their table in one line.
  import dataclasses

  import numpy as np

  from mjx_flipper.core import robot, robot_v4, spec, task, world
  from mjx_flipper.training import checkpoint, policy_files, run_config
  v3 = task.EnvConfig(state=spec.TINY, world=world.WorldConfig(robot=robot.RobotConfig()))
  config = json.loads(json.dumps({"env": dataclasses.asdict(v3), "agent": {
      "name": "q-learning", "config": {}}}))
  assert run_config.env_config_from(config).world.robot == robot.RobotConfig()
  config["env"]["world"]["robot"] = json.loads(json.dumps(dataclasses.asdict(
      robot_v4.RobotConfigV4())))
  assert run_config.env_config_from(config).world.robot == world.DEFAULT_ROBOT
  run = tmp_path / "v3"
  policy_files.save_table(run, np.zeros((spec.TINY.n_states, spec.N_ACTIONS), np.float32), v3)
  with pytest.raises(checkpoint.CheckpointError, match="trained on another robot"):
    policy_files.load_table(run)


def test_every_field_a_new_run_writes_is_one_a_resume_knows():
  from mjx_flipper.training import run_config, training_run
  config = training_run.new_config(backend="cpu", num_envs=2, population=2, pbt=True,
                                   member_temperatures=[0.2, 1.0])
  assert set(config) <= set(run_config.RUN_FIELDS)
  run_config.check_run_fields(json.loads(json.dumps(config)))  # What it writes, it reads.


def test_train_parses_each_run_field_as_config_json_is_read():
  """One schema: a train flag that sets a run field has that field's type or choices."""
  from mjx_flipper.training import run_config
  for action in train.parser()._actions:
    check = run_config.RUN_FIELDS.get(action.dest)
    if check is None or action.dest == "backend":  # The flag also takes "auto".
      continue
    if isinstance(check, tuple):
      assert (action.choices and set(check) <= set(action.choices)) or (
          check == (True, False) and action.nargs == 0), action.dest
    else:
      assert action.type is check, action.dest


@pytest.mark.parametrize("path, value, words", [
    (("num_envs",), "2", "num_envs"), (("seed",), -1, "seed"), (("population",), 0, "population"),
    (("heldout_stairs",), 10**9, "heldout_stairs"),
    (("population",), 2, "validation_stairs: missing"),  # A population's fields are not there.
    (("env", "world", "robot", "flipper_range_deg"), [90.0, -70.0], "low < high"),
    (("agent", "preset"), 5, "agent.preset"), (("agent", "preset"), "genius", "agent.preset"),
])
def test_every_reader_of_a_run_refuses_an_edited_config(copy, tmp_path, run_main, path, value,
                                                        words):
  from mjx_flipper import export
  _edit(copy, path, value)
  rc, _, err = run_main(export.main, "--checkpoint", copy, "--out", tmp_path / "p.npz")
  assert rc == 2 and len(err.strip().splitlines()) == 1 and words in err, err
  assert not (tmp_path / "p.npz").exists()
  _refused(run_main, copy, "config.json", words)


def test_every_physical_range_holds_its_default_and_names_a_unit_or_reason():
  import dataclasses

  from mjx_flipper.core import reward, robot, robot_v4, task
  for cls in (robot.RobotConfig, robot_v4.RobotConfigV4, task.EnvConfig, reward.RewardConfig):
    fields = {f.name for f in dataclasses.fields(cls)}
    # Both robots share one table of ranges, so a name may be the other robot's field.
    assert set(cls.RANGES) <= fields | set(robot.ROBOT_RANGES), cls
    if cls in (robot.RobotConfig, robot_v4.RobotConfigV4):  # Every figure of a robot.
      assert fields <= set(cls.RANGES), (cls.__name__, fields - set(cls.RANGES))
    for name, (lo, hi, why) in cls.RANGES.items():
      if name not in fields:
        continue
      value = getattr(cls(), name)
      for v in value if isinstance(value, tuple) else (value,):
        assert lo <= v <= hi and lo < hi and why, (cls.__name__, name, v)


def test_a_flag_of_a_ranged_field_takes_what_config_json_may_hold():
  import argparse

  from mjx_flipper.core import robot_v4
  from mjx_flipper.training import flags
  friction = flags.physical(robot_v4.RobotConfigV4, "friction")
  assert friction("0.7") == 0.7
  for text in ("5", "0", "-1", "nan", "x"):
    with pytest.raises(argparse.ArgumentTypeError):
      friction(text)
