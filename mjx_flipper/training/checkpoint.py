"""Orbax checkpoints of the whole training carry, with a JSON config beside them.

Layout of a run directory:
  config.json          what was trained (env and state spec, agent name and config, backend,
                       envs, seed)
  checkpoints/<tick>/  orbax checkpoints; the newest two are kept, written atomically (orbax
                       writes a temporary directory and renames it when complete), so a crash
                       or a full disk mid-save leaves the previous checkpoint intact.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import re
import sys
import threading
from pathlib import Path

import jax
import numpy as np
import orbax.checkpoint as ocp

from mjx_flipper import agents
from mjx_flipper.core import distributed, spec, task
from mjx_flipper.io import errors, outdir, schema
from mjx_flipper.training import flags, train_tick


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
  config = schema.decode(agents.config_class(name), section.get("config", {}), "agent.config")
  size = d.get("population") or 1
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


def register_checks() -> None:
  """Field checks of config.json's env section: the variant flags' own argparse types and
  choices, and the ranges the code relies on."""
  if schema.FIELD_CHECKS:
    return
  import argparse

  from mjx_flipper.core import randomize, robot
  from mjx_flipper.training import flags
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
  schema.register("RobotConfig", "flipper_range_deg", angle_range)


def _leaf_name(path) -> str:
  return ".".join(str(getattr(k, "name", getattr(k, "key", getattr(k, "idx", k)))) for k in path)


def _as_tree(train, env, physics) -> dict:
  env_d = env._asdict()
  env_d["stair"] = env.stair._asdict()
  # The agent's state is opaque here: its leaves by path, whatever pytree the agent keeps.
  agent_d = {_leaf_name(p): x for p, x in jax.tree_util.tree_flatten_with_path(train.agent)[0]}
  train_d = {"agent": agent_d, "key": train.key, "counters": train.counters._asdict()}
  return {"train": train_d, "env": env_d, "physics": dict(physics)}


def _from_tree(tree: dict, template):
  """(train, env, physics) from a restored tree; `template`: the run's agent state (its
  structure; e.g. `jax.eval_shape` of the agent's init) to put the saved leaves back into."""
  env = dict(tree["env"])
  # Checkpoints from before terrain kinds hold stairs only: kind 0, no rubble seed.
  stair = {"kind": np.zeros_like(env["stair"]["n_steps"]),
           "seed": np.zeros_like(env["stair"]["n_steps"]), **env["stair"]}
  env["stair"] = task.Stairs(**stair)
  saved, key = dict(tree["train"]["agent"]), tree["train"].get("key")
  if key is None:  # Written before the agent protocol: the run's key sat in the agent's state.
    key = saved.pop("key")
  paths, treedef = jax.tree_util.tree_flatten_with_path(template)
  names = [_leaf_name(p) for p, _ in paths]
  if sorted(names) != sorted(saved):
    raise KeyError(f"agent state holds {sorted(saved)}, this agent keeps {sorted(names)}")
  agent_state = jax.tree_util.tree_unflatten(treedef, [saved[k] for k in names])
  train = train_tick.TrainState(agent_state, key,
                                train_tick.Counters(**tree["train"]["counters"]))
  return train, task.EnvState(**env), tree["physics"]


def _agent_template(run_dir: Path):
  """The structure of the agent state a run's config.json says it trained, and its run id."""
  config = read_config(run_dir)
  cfg, agent = env_config_from(config), agent_from(config)
  n_envs = config.get("num_envs")  # A per-env agent state (PPO's rollout) needs it.
  n_envs = n_envs if isinstance(n_envs, int) and not isinstance(n_envs, bool) and n_envs > 0 else 1
  return jax.eval_shape(lambda: agents.init_state(agent, jax.random.PRNGKey(0), cfg.state.n_states,
                                                 spec.N_ACTIONS, n_envs)), config.get("run_id")


def _not_this_runs(mgr, run_dir: Path, k: int, train, run_id: str | None) -> str | None:
  """Why checkpoint `k` is not one this run saved as `k`, or None: a link to elsewhere, a
  renamed step (its tick is not its name), another run's (its run id)."""
  if (Path(run_dir) / "checkpoints" / str(k)).is_symlink():
    return f"checkpoint {k} is a link, not a checkpoint this run saved"
  tick = int(train.counters.ticks)
  if tick != k:
    return f"checkpoint {k} holds tick {tick} (renamed or copied)"
  try:
    theirs = (mgr.metadata(k).custom_metadata or {}).get("run_id")
  except Exception:  # noqa: BLE001  No step metadata (an older checkpoint): no id to compare.
    theirs = None
  if run_id and theirs and theirs != run_id:
    return f"checkpoint {k} is another run's (run id {theirs}, config.json's {run_id})"
  return None


@contextlib.contextmanager
def _orbax_quiet():
  """Orbax logs its own ERROR lines for a damaged file; ours is the one line the user sees."""
  absl_log = logging.getLogger("absl")
  level = absl_log.level
  absl_log.setLevel(logging.CRITICAL)
  try:
    yield
  finally:
    absl_log.setLevel(level)


def manager(run_dir: Path, writer: bool = False) -> ocp.CheckpointManager:
  """`writer`: the run's one training process (it holds the run's lock), which also removes
  what a save cut short (a full disk) left half-written; a reader never touches it."""
  with _orbax_quiet():  # It reads the existing checkpoints' metadata.
    return ocp.CheckpointManager(
        Path(run_dir).absolute() / "checkpoints",
        options=ocp.CheckpointManagerOptions(max_to_keep=2, create=True,
                                             cleanup_tmp_directories=writer))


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
  except schema.SchemaError as e:
    raise CheckpointError(f"{path}: bad field {e}") from None
  return config


def save(mgr: ocp.CheckpointManager, step: int, train, env, physics,
         run_id: str | None = None) -> None:
  """Writes checkpoint `step` (the run's tick) of the run `run_id` (config.json's; its
  checkpoints carry it, so another run's copied in are told apart)."""
  # Orbax refuses zero-size arrays (e.g. MJX's empty `act`); a backend restores those itself.
  physics = {k: v for k, v in physics.items() if np.size(v)}
  # Host arrays, so that any machine can restore (and resume or evaluate) the checkpoint. With
  # several hosts the env-sharded leaves are gathered first; orbax then writes once.
  tree = jax.tree.map(distributed.to_host, _as_tree(train, env, physics))
  _drop_the_noise_of_failed_saves()
  try:
    with _orbax_quiet():  # A failed write logs orbax's traceback from its thread; we raise.
      mgr.save(step, args=ocp.args.StandardSave(tree), force=True,
               custom_metadata={"run_id": run_id} if run_id else None)
      mgr.wait_until_finished()
  except Exception as e:
    code = _write_errno(e)
    if code is None:
      raise
    with _orbax_quiet(), contextlib.suppress(Exception):
      mgr.close()  # The run ends here.
    # Orbax's threads may still log the failure (ERROR lines, tracebacks) after the close.
    logging.getLogger("absl").setLevel(logging.CRITICAL)
    # Orbax renames a checkpoint into place only once complete: the older ones are whole. What
    # it left half-written goes when the resume's `manager(writer=True)` opens the run.
    raise OSError(code, os.strerror(code), str(Path(str(mgr.directory)) / str(step))) from None


def _drop_the_noise_of_failed_saves() -> None:
  """Orbax gives up on a save at its first failed write and closes its asyncio loop while
  tensorstore's other writes still run; as they end they report to that closed loop ("Event
  loop is closed", unraisable) and to asyncio's log ("Task exception was never retrieved"),
  dozens of tracebacks around the one line that says what happened. Only those (the ones
  that name orbax or that closed loop) go."""
  global _NOISE_DROPPED
  if _NOISE_DROPPED:
    return
  _NOISE_DROPPED = True
  hook = sys.unraisablehook

  def unraisable(u):
    text = f"{u.exc_value} {u.object!r}"
    if not ("Event loop is closed" in text or "orbax" in text):
      hook(u)

  def orbax_task(r) -> bool:  # A write task's exception, which nothing will now retrieve.
    text = f"{r.getMessage()} {r.exc_info[1] if r.exc_info else ''}"
    return "orbax" in text or "Event loop is closed" in text

  thread_hook = threading.excepthook

  def thread_exception(a):  # Orbax's own writer threads, ending with the failure.
    if "orbax" not in f"{a.exc_value} {a.thread!r}":
      thread_hook(a)

  sys.unraisablehook = unraisable
  threading.excepthook = thread_exception
  logging.getLogger("asyncio").addFilter(lambda r: not orbax_task(r))


_NOISE_DROPPED = False
_OS_ERROR_CODE = re.compile(r"os_error_code='?(\d+)")


def _write_errno(e: BaseException | None) -> int | None:
  """The errno of a write the machine refused (`flags.WRITE_ERRNOS`) behind an orbax error,
  or None: tensorstore reports it in a ValueError's text ("... [os_error_code='28']")."""
  for _ in range(8):  # A chain's few links (and never round a cycle).
    if e is None:
      break
    code = e.errno if isinstance(e, OSError) else None
    found = _OS_ERROR_CODE.search(str(e))
    code = code or (int(found.group(1)) if found else None)
    if code in flags.WRITE_ERRNOS:
      return code
    e = e.__cause__ or e.__context__
  return None


def latest_step(run_dir: Path) -> int | None:
  """The newest complete checkpoint's tick, or None (orbax never lists a half-written one)."""
  if not (Path(run_dir) / "checkpoints").is_dir():
    return None
  with _orbax_quiet():
    mgr = ocp.CheckpointManager(Path(run_dir).absolute() / "checkpoints",
                                options=ocp.CheckpointManagerOptions(create=False))
    try:
      return mgr.latest_step()
    finally:
      mgr.close()


def restore(run_dir: Path, step: int | None = None, set_aside_damaged: bool = False):
  """(train, env, physics, step) of the newest (or given) checkpoint under run_dir.

  `set_aside_damaged` (a resume, which will write those steps again): newer checkpoints that
  could not be read are renamed `<step>.damaged`, kept but out of orbax's way."""
  with _orbax_quiet():
    return _restore(run_dir, step, set_aside_damaged)


def _restore(run_dir: Path, step: int | None, set_aside_damaged: bool = False):
  template, run_id = _agent_template(run_dir)
  mgr = manager(run_dir)
  try:
    # Orbax keeps the newest two: a damaged newest one falls back to the intact older one.
    steps = sorted(mgr.all_steps(), reverse=True) if step is None else [step]
    if not steps:
      raise CheckpointError(f"{run_dir}: no checkpoint found")
    problems = []
    for k in steps:
      try:
        tree = mgr.restore(k, args=ocp.args.StandardRestore())
        train, env, physics = _from_tree(tree, template)
      except (KeyError, TypeError) as e:
        problems.append(f"checkpoint {k} has another layout ({e})")
      except Exception as e:  # noqa: BLE001  Orbax raises many types for a damaged directory.
        problems.append(f"checkpoint {k} is unreadable ({type(e).__name__})")
      else:
        foreign = _not_this_runs(mgr, run_dir, k, train, run_id)
        if foreign:
          problems.append(foreign)
          continue
        if problems:
          moved = _set_aside(run_dir, [b for b in steps if b > k]) if set_aside_damaged else ""
          print(f"warning: {run_dir}: {problems[0]}; using checkpoint {k}{moved}", file=sys.stderr)
        return train, env, physics, k
    raise CheckpointError(f"{run_dir}: {problems[0]}")
  finally:
    # Orbax's async machinery outlives a failed restore and prints "Event loop is closed" at
    # exit unless the manager is closed here.
    mgr.close()


def _set_aside(run_dir: Path, steps) -> str:
  """Renames the checkpoint dirs of `steps` to `<step>.damaged` (never deleted); says where."""
  names = []
  for k in steps:
    src = Path(run_dir) / "checkpoints" / str(k)
    dst = src.with_name(f"{k}.damaged")
    n = 2
    while dst.exists():
      dst, n = src.with_name(f"{k}.damaged{n}"), n + 1
    if src.exists():
      src.rename(dst)
      names.append(f"checkpoints/{dst.name}")
  return f" (the damaged one kept as {', '.join(names)})" if names else ""


def run_dir_of(path: Path) -> Path:
  """The run directory a --checkpoint names: the run itself, its config.json, or one of its
  checkpoints/<tick> dirs; anything else is a one-line CheckpointError naming `path`."""
  path = Path(path)
  if path.is_file():
    if path.name == "config.json":
      return path.parent
    raise CheckpointError(f"{path}: a file, not a training run directory (or an exported "
                          "policy .npz)")
  if (path / "config.json").exists():
    return path
  if path.parent.name == "checkpoints" and (path.parent.parent / "config.json").exists():
    return path.parent.parent
  return path  # read_config then says it has no config.json, naming this path.


def step_named(path: Path, run_dir: Path) -> int | None:
  """The checkpoint step `path` names (RUN/checkpoints/<tick>), or None for the newest."""
  path = Path(path)
  if path.resolve() == Path(run_dir).resolve() or path.name == "config.json":
    return None
  if not path.name.isdigit():
    raise CheckpointError(f"{path}: not a checkpoint step of {run_dir}")
  return int(path.name)
