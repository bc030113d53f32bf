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
from mjx_flipper.evaluation import policy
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
  _register_checks()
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
  _register_checks()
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


def _register_checks() -> None:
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


def _step_named(path: Path, run_dir: Path) -> int | None:
  """The checkpoint step `path` names (RUN/checkpoints/<tick>), or None for the newest."""
  path = Path(path)
  if path.resolve() == Path(run_dir).resolve() or path.name == "config.json":
    return None
  if not path.name.isdigit():
    raise CheckpointError(f"{path}: not a checkpoint step of {run_dir}")
  return int(path.name)


def load_q_table(path: Path, member: int | None = None) -> tuple[np.ndarray, spec.StateSpec]:
  """The Q-table and its state spec from a run directory (its newest checkpoint) or from one
  of its checkpoints/<tick> (that one): the deployed table, or a population's `member`."""
  path = Path(path)
  if not path.exists():
    raise CheckpointError(f"{path}: no such checkpoint")
  run_dir = run_dir_of(path)
  config = read_config(run_dir)
  cfg, agent = env_config_from(config), agent_from(config)
  if not hasattr(agent, "table"):
    raise CheckpointError(f"{path}: a {agent.name} run holds a network policy, not a Q-table")
  size = getattr(agent, "size", 1)
  if member is not None and not 0 <= member < size:
    raise CheckpointError(f"{path}: no member {member}; its population has "
                          + (f"members 0-{size - 1}" if size > 1 else "one table"))
  train, _, _, _ = restore(run_dir, _step_named(path, run_dir))
  q = np.asarray(agent.table(train.agent) if member is None or size == 1
                 else agent.tables(train.agent)[member])
  if q.shape != (cfg.state.n_states, spec.N_ACTIONS):
    raise CheckpointError(f"{path}: Q-table shape {q.shape} does not match its state spec")
  return q, cfg.state


def save_table(run_dir: Path, q: np.ndarray, cfg: task.EnvConfig) -> None:
  """Writes a hand-made or imported Q-table as a run directory that eval and drive read."""
  import jax.numpy as jnp
  run_dir = Path(run_dir)
  run_dir.mkdir(parents=True, exist_ok=True)
  agent = agents.make()
  write_config(run_dir, config_dict(cfg, agent, backend="table", num_envs=1, seed=0))
  train = train_tick.init_train_state(cfg, agent, jnp.zeros(2, jnp.uint32))
  train = train_tick.with_table(agent, train, jnp.asarray(q))
  stair = task.Stairs(*(jnp.zeros(1, t) for t in (jnp.int32, jnp.float32, jnp.float32,
                                                    jnp.int32, jnp.int32, jnp.int32)))
  env = task.init_env_state(stair, jnp.zeros((1, 3)))
  save(manager(run_dir), 0, train, env, {})


def newest_run(root: Path = Path("runs")) -> Path:
  """The most recently written training output dir under `root`."""
  runs = sorted(Path(root).glob("*/config.json"), key=lambda p: p.stat().st_mtime)
  if not runs:
    raise CheckpointError(f"no training run under {root}/; pass --checkpoint DIR")
  return runs[-1].parent


def check_robot(path: Path) -> None:
  """Refuses a table learned on another robot (e.g. the sphere-roller tracks) or sensor
  layout: its states and actions would mean other things on this one."""
  path = Path(path)
  run_dir = run_dir_of(path)
  _check_robot_config(path, read_config(run_dir)["env"]["world"]["robot"])


def read_policy_file(path: Path):
  """(kind, state spec, robot config, payload) of an exported policy file (`policy.save`):
  kind "table" with a `policy.SparseTable` of the file's visited rows, or another kind (a
  network's) with its arrays {name: array}, checked by `load_policy`."""
  import zipfile
  _register_checks()
  try:
    with np.load(path, allow_pickle=False) as z:
      kind = str(z["kind"]) if "kind" in z else "table"  # Files of before networks: tables.
      st = schema.decode(spec.StateSpec, json.loads(str(z["spec"])), "spec")
      robot_cfg = json.loads(str(z["robot"]))
      arrays = {k: np.asarray(z[k]) for k in z.files if k not in ("kind", "spec", "robot",
                                                                   "source")}
  except schema.SchemaError as e:
    raise CheckpointError(f"{path}: bad field {e}") from None
  except (OSError, ValueError, KeyError, TypeError, AttributeError, EOFError, RecursionError,
          zipfile.BadZipFile) as e:
    raise CheckpointError(f"{path}: not a policy file ({type(e).__name__})") from None
  if not isinstance(robot_cfg, dict):
    raise CheckpointError(f"{path}: bad field robot: expected an object, got {robot_cfg!r}")
  if kind != "table":
    return kind, st, robot_cfg, arrays
  states, rows = arrays.get("states"), arrays.get("rows")
  if states is None or rows is None:
    raise CheckpointError(f"{path}: not a policy file (no states or rows)")
  rows = rows.astype(np.float32) if np.issubdtype(rows.dtype, np.number) else rows
  if states.ndim != 1 or not np.issubdtype(states.dtype, np.integer):
    raise CheckpointError(f"{path}: its states are not a list of state indices")
  if rows.shape != (len(states), spec.N_ACTIONS) or np.any(states < 0) or np.any(
      states >= st.n_states):
    raise CheckpointError(f"{path}: its rows do not match its state spec")
  if len(np.unique(states)) != len(states):  # Which of two rows for a state is meant?
    raise CheckpointError(f"{path}: it holds {len(states) - len(np.unique(states))} state(s) "
                          "twice; not a usable table")
  if not np.all(np.isfinite(rows)):
    raise CheckpointError(f"{path}: {int(np.sum(~np.isfinite(rows).all(1)))} rows hold NaN "
                          "or inf; not a usable table")
  return kind, st, robot_cfg, policy.SparseTable(states, rows, st.n_states)


def _check_robot_config(path, saved: dict) -> None:
  from mjx_flipper.core import world
  here = json.loads(json.dumps(dataclasses.asdict(world.DEFAULT_ROBOT)))
  diff = sorted(k for k in set(saved) | set(here) if saved.get(k) != here.get(k))
  if diff:
    raise CheckpointError(f"{path}: trained on another robot (differs in {', '.join(diff[:3])})"
                          "; retrain it on this one")


def check_rangefinders(path, st: spec.StateSpec) -> None:
  from mjx_flipper.core import robot
  if any(i >= len(robot.RANGEFINDERS) for i in st.rangefinders):
    raise CheckpointError(f"{path}: its state spec reads rangefinders this robot does not have")


def load_table(path: Path, member: int | None = None) -> tuple[np.ndarray, spec.StateSpec]:
  """A run's (or an exported policy's) Q-table and state spec, checked against this robot's
  sensors and build: the deployed table, or a population's `member`. A network policy is
  refused (`load_policy` reads any kind)."""
  path = Path(path)
  if path.is_file() and path.suffix.lower() == ".npz":
    if member is not None:
      raise CheckpointError(f"{path}: a policy file holds one policy, not a population")
    kind, st, robot_cfg, q = read_policy_file(path)
    if kind != "table":
      raise CheckpointError(f"{path}: holds a {kind} policy, not a Q-table")
    _check_robot_config(path, robot_cfg)
  else:
    q, st = load_q_table(path, member)
    check_robot(path)
  check_rangefinders(path, st)
  return q, st


def load_policy(path: Path, member: int | None = None, kind: str | None = None) -> policy.Policy:
  """The policy of a training run directory (its deployed member, or a population's
  `member`), of one of its checkpoints, or of a policy file, checked against this robot.
  `kind` ("table", "network"): refuse any other. Errors are `CheckpointError`."""
  path = Path(path)
  if path.is_file() and path.suffix.lower() == ".npz":
    if member is not None:
      raise CheckpointError(f"{path}: a policy file holds one policy, not a population")
    got, st, robot_cfg, payload = read_policy_file(path)
    if got not in policy.KINDS:
      raise CheckpointError(f"{path}: a policy of unknown kind {got!r}")
    _check_robot_config(path, robot_cfg)
    check_rangefinders(path, st)
    pol = (policy.Table(payload, st) if got == "table"
           else _policy_from_arrays(payload, st, path, policy.KINDS[got]))
  elif (agent := _network_agent(path)) is not None:
    if member is not None:
      raise CheckpointError(f"{path}: a {agent.name} run has one policy, not a population")
    run_dir = run_dir_of(path)
    st = env_config_from(read_config(run_dir)).state
    train, _, _, _ = restore(run_dir, _step_named(path, run_dir))
    check_robot(path)
    check_rangefinders(path, st)
    pol = _policy_from_arrays(agent.export(train.agent), st, path,
                              policy.KINDS[agent.policy_kind])
  else:
    pol = policy.Table(*load_table(path, member))
  if kind is not None and pol.kind != kind:
    raise CheckpointError(
        f"{path}: holds a {pol.kind} policy; this needs a {kind}"
        + (" (a run of --algorithm ppo)" if kind == "network" else " (a table agent's run)"))
  return pol


def _network_agent(path: Path):
  """The agent of the run `path` is in, if it deploys no table; else None."""
  if not path.exists():
    return None  # `load_table` says so.
  agent = agent_from(read_config(run_dir_of(path)))
  return None if hasattr(agent, "table") else agent


def _policy_from_arrays(arrays, st, path, cls):
  try:
    return cls.from_arrays(arrays, st, f"{path}: ")
  except ValueError as e:
    raise CheckpointError(str(e)) from None
