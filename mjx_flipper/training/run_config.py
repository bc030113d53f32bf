"""A run's config.json: what rebuilds the run (its env and state spec, agent, backend, envs,
seed, population and probe settings), written with its layout's `version` and read back as
strictly as the flags parse them (`io.schema`), older versions migrated by version."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from mjx_flipper import agents
from mjx_flipper.core import randomize, robot, task
from mjx_flipper.core import spec as spec_lib
from mjx_flipper.io import errors, outdir, schema
from mjx_flipper.training import flags


class CheckpointError(errors.InputError):
  """A checkpoint that is missing, corrupt or from another configuration."""


# config.json's layout, written as its `version`. 1: files without the field (those written
# before the agent protocol keep the table's settings in `env.q`); 2: today's, with the agent
# section. A file is read by its version and migrated to today's.
CONFIG_VERSION = 2


def config_dict(cfg: task.EnvConfig, agent, preset: str | None = None, **extra) -> dict:
  """config.json's content: its version, the env, the agent (name, `--agent` preset, config)
  and `extra`."""
  return {"version": CONFIG_VERSION, "env": dataclasses.asdict(cfg),
          "agent": {**agents.as_dict(agent), "preset": preset}, **extra}


def _migrate(d: dict) -> dict:
  """A config.json of any version this code reads, in today's layout; SchemaError names a
  version it does not read (another program's, or a newer mjx_flipper's)."""
  version = d.get("version", 1)
  if isinstance(version, bool) or not isinstance(version, int) \
      or not 1 <= version <= CONFIG_VERSION:
    raise schema.SchemaError(f"version: {version!r}; this mjx_flipper reads config versions "
                             f"1 to {CONFIG_VERSION}")
  if version == 1:
    d = _from_version_1(d)
  return d


def _from_version_1(d: dict) -> dict:
  """Version 1 in version 2's layout: before the agent protocol the table's settings were
  `env.q` (with `target` "expected" for expected SARSA) and the preset name was `agent`."""
  env = d.get("env")
  if isinstance(env, dict) and "q" in env and not isinstance(d.get("agent"), dict):
    env = dict(env)
    q = env.pop("q")
    q = dict(q) if isinstance(q, dict) else q
    target = q.pop("target", "max") if isinstance(q, dict) else "max"
    name = "expected-sarsa" if target == "expected" else agents.DEFAULT
    preset = d.get("agent") if isinstance(d.get("agent"), str) else None
    d = {**d, "env": env, "agent": {"name": name, "preset": preset, "config": q}}
  return {**d, "version": 2}


def env_config_from(d: dict) -> task.EnvConfig:
  """The run's EnvConfig from its config dict, checked field by field as strictly as the
  flags (`schema`); SchemaError names the bad field."""
  register_checks()
  if not isinstance(d, dict) or "env" not in d:
    raise schema.SchemaError("env: missing")
  d = _migrate(d)
  for section in ("state", "reward", "world"):  # What every run has saved.
    if isinstance(d["env"], dict) and section not in d["env"]:
      raise schema.SchemaError(f"env.{section}: missing")
  return schema.decode(task.EnvConfig, d["env"], "env")


def agent_from(d: dict):
  """The run's agent from its config dict (`agent.name`, `agent.config`), checked as strictly
  as the env; SchemaError names the bad field."""
  register_checks()
  d = _migrate(d)
  section = d.get("agent")
  if not isinstance(section, dict):
    raise schema.SchemaError("agent: missing")
  name = section.get("name")
  if name not in agents.REGISTRY:
    raise schema.SchemaError(f"agent.name: must be one of {', '.join(agents.names())}, got "
                             f"{name!r}")
  unknown = sorted(set(section) - {"name", "preset", "config"})
  if unknown:
    raise schema.SchemaError(f"agent.{unknown[0]}: unknown field")
  preset = section.get("preset")
  if preset is not None and (not isinstance(preset, str) or preset not in agents.PRESETS):
    raise schema.SchemaError(f"agent.preset: must be one of {', '.join(agents.PRESETS)} or "
                             f"null, got {preset!r}")
  config = schema.decode(agents.config_class(name), section.get("config", {}), "agent.config")
  size = d.get("population", 1)
  size = 1 if size is None else size
  if isinstance(size, bool) or not isinstance(size, int) or size < 1:
    raise schema.SchemaError(f"population: expected a positive integer, got {size!r}")
  temps = d.get("member_temperatures")
  if temps is not None and not (
      isinstance(temps, list) and all(isinstance(t, (int, float)) and not isinstance(t, bool)
                                      for t in temps)):
    raise schema.SchemaError(f"member_temperatures: expected a list of numbers, got {temps!r}")
  try:
    return agents.with_population(agents.make(name, config), size, temps)
  except ValueError as e:
    raise schema.SchemaError(f"member_temperatures: {e}") from None


def _boolean(v):
  if type(v) is not bool:
    raise ValueError(f"must be true or false, got {v!r}")


def register_checks() -> None:
  """Field checks of config.json's env section: the variant flags' own argparse types and
  choices, and the ranges the code relies on."""
  if schema.FIELD_CHECKS:
    return
  parser = argparse.ArgumentParser(add_help=False)
  flags.add_variant_flags(parser)
  table_config = agents.config_class(agents.DEFAULT).__name__  # What the agent flags set.
  ppo_config = agents.config_class("ppo")
  ppo_fields = {f.name for f in dataclasses.fields(ppo_config)}
  for action in parser._actions:
    if action.dest in flags.VARIANT_FLAGS and action.dest != "anneal_episodes":  # 0 = constant.
      section, field = flags.VARIANT_FLAGS[action.dest]
      owner = ("RewardConfig" if section == "reward" else
               ppo_config.__name__ if field in ppo_fields and field != "gamma" else table_config)
      if action.type is None and not action.choices:  # An on/off switch: a bool is saved.
        schema.register(owner, field, _boolean)
        continue
      schema.register(owner, field, schema.one_of(action.choices) if action.choices
                      else schema.by_flag_type(action.type))

  def at_least_zero(v):
    if v < 0:
      raise ValueError(f"must be 0 or more, got {v}")

  def unit_interval_open(v):
    if not 0.0 <= v < 1.0:
      raise ValueError(f"must be in [0, 1), got {v}")

  def increasing(v):
    if any(b <= a for a, b in zip(v, v[1:])):
      raise ValueError(f"bin edges must increase, got {list(v)}")

  def rangefinders(v):
    bad = [i for i in v if not 0 <= i < len(robot.RANGEFINDERS)]
    if bad or len(set(v)) != len(v):
      raise ValueError(f"indices must be distinct, in [0, {len(robot.RANGEFINDERS)}), got "
                       f"{list(v)}")

  def angle_range(v):
    if len(v) != 2 or not v[0] < v[1]:
      raise ValueError(f"expected [low, high] with low < high, got {list(v)}")

  schema.register(table_config, "anneal_episodes", at_least_zero)
  schema.register(table_config, "gamma", unit_interval_open)

  def at_least(lo, hi=10**6):
    def check(v):
      if not lo <= v <= hi:
        raise ValueError(f"must be in [{lo}, {hi}], got {v}")
    return check

  p = ppo_config.__name__
  for field in ("gamma", "gae_lambda", "clip"):
    schema.register(p, field, unit_interval_open)
  for field in ("value_cost", "max_grad_norm"):
    schema.register(p, field, at_least(0.0, 1e3))
  for field, hi in (("epochs", 100), ("minibatches", 4096), ("hidden_size", 4096),
                    ("hidden_layers", 16)):
    schema.register(p, field, at_least(1, hi))
  schema.register("EnvConfig", "schedule", schema.one_of(randomize.SCHEDULES))
  # Registered families are known when a config is read, not when the checks were made.
  schema.register("EnvConfig", "terrain", lambda v: schema.one_of(randomize.terrains())(v))
  schema.register("StateSpec", "rangefinders", rangefinders)
  for field in ("horizontal_edges", "tilted_edges", "attitude_edges", "roll_edges",
                "pitch_change_edges"):
    schema.register("StateSpec", field, increasing)
  schema.register("RewardConfig", "pitch_change_edges", increasing)
  for robot_config in ("RobotConfig", "RobotConfigV4"):
    schema.register(robot_config, "flipper_range_deg", angle_range)


# config.json's top level: each run field, read as the train flag of the same name parses it
# (`flags`; `tests/integration/test_saved_config.py` holds train's flags to these), so every command that
# reads a run (resume, eval, export, drive, the Gym env) refuses what the flags would. A
# tuple: the values it may take; None: a section decoded above, or a field set by the code.
RUN_FIELDS = {
    "version": None, "env": None, "agent": None, "run_id": None,
    # table: a dir `policy_files.save_table` wrote, no training run.
    "backend": ("mjx", "cpu", "table"), "physics_impl": ("jax", "warp"),
    "num_envs": flags.num_envs,
    "seed": flags.seed, "devices": flags.positive_int, "num_processes": flags.positive_int,
    "state_spec": tuple(spec_lib.PRESETS), "episodes": flags.positive_int,
    "steps": flags.positive_int, "checkpoint_every": flags.positive_int,
    "threads": flags.positive_int, "init_from": None, "transfer_rate": flags.rate,
    "population": flags.positive_int, "validation_stairs": flags.stairs_per_cell,
    "validate_every": flags.count, "validation_stream": flags.seed, "pbt": (True, False),
    "member_temperatures": flags.temperatures, "heldout_every": flags.count,
    "heldout_stairs": flags.stairs_per_cell, "heldout_share": flags.share,
}
# What a population's run writes beside `population` (`training_run.new_config`).
POPULATION_FIELDS = ("validation_stairs", "validate_every", "validation_stream", "pbt")


def check_run_fields(d: dict) -> None:
  """Refuses (SchemaError, naming the field) a top-level field of config.json the flags would
  refuse, an unknown one, or fields that contradict each other."""
  unknown = sorted(set(d) - set(RUN_FIELDS))
  if unknown:  # A typo or another program's field: nothing reads it, so it must not be there.
    raise schema.SchemaError(f"{unknown[0]}: unknown field")
  for field in ("num_envs", "backend"):
    if d.get(field) is None:
      raise schema.SchemaError(f"{field}: missing")
  for field, check in RUN_FIELDS.items():
    v = d.get(field)
    if v is None or check is None:
      continue
    try:
      if isinstance(check, tuple):
        if isinstance(v, bool) != isinstance(check[0], bool) or v not in check:
          raise ValueError(f"must be one of {', '.join(map(str, check))}, got {v!r}")
      else:
        schema.by_flag_type(check)(v)
    except ValueError as e:
      raise schema.SchemaError(f"{field}: {e}") from None
  size = d.get("population", 1)
  if size is not None and size > 1:
    missing = [f for f in POPULATION_FIELDS if d.get(f) is None]
    if missing:
      raise schema.SchemaError(f"{missing[0]}: missing for a population of {size}")
    if size > d["num_envs"]:
      raise schema.SchemaError(f"population: {size} members need {size} worlds, num_envs is "
                               f"{d['num_envs']}")
  impl = d.get("physics_impl")
  if d["backend"] == "mjx" and impl is None:
    raise schema.SchemaError("physics_impl: missing; an mjx run has jax or warp")
  if d["backend"] == "cpu" and impl is not None:
    raise schema.SchemaError(f"physics_impl {impl!r}: a cpu run has none (MuJoCo C)")
  label = d.get("state_spec")
  if label is not None and spec_lib.PRESETS[label] != env_config_from(d).state:
    raise schema.SchemaError(f"state_spec {label!r}: env.state holds another state spec")


def write_config(run_dir: Path, config: dict) -> None:
  outdir.write_atomic(Path(run_dir) / "config.json", json.dumps(config, indent=2))


def read_config(run_dir: Path) -> dict:
  """The run's config.json, checked to rebuild an `EnvConfig` (else one-line CheckpointError)."""
  path = Path(run_dir) / "config.json"
  if not path.is_file():
    raise CheckpointError(f"{run_dir}: no config.json; not a training output directory")
  try:
    config = json.loads(path.read_text())
  except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as e:
    raise CheckpointError(f"{path}: corrupt config ({type(e).__name__})") from None
  except OSError as e:
    raise CheckpointError(f"{path}: unreadable ({e.strerror})") from None
  if not isinstance(config, dict) or "env" not in config:
    raise CheckpointError(f"{path}: corrupt config (no 'env' section)")
  try:
    config = _migrate(config)
    env_config_from(config)
    agent_from(config)
    check_run_fields(config)
  except schema.SchemaError as e:
    raise CheckpointError(f"{path}: bad field {e}") from None
  return config
