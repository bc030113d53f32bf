"""What a run deploys, read and written: its Q-table or policy from a run directory, one of its
checkpoints or an exported policy file (`evaluation.policy.save`), checked against this
robot's build and sensors. Errors are `checkpoint.CheckpointError`, one line each."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from mjx_flipper import agents
from mjx_flipper.core import spec, task
from mjx_flipper.evaluation import policy
from mjx_flipper.io import schema
from mjx_flipper.training import checkpoint, run_config, train_tick
from mjx_flipper.training.checkpoint import CheckpointError


def load_q_table(path: Path, member: int | None = None) -> tuple[np.ndarray, spec.StateSpec]:
  """The Q-table and its state spec from a run directory (its newest checkpoint) or from one
  of its checkpoints/<tick> (that one): the deployed table, or a population's `member`."""
  path = Path(path)
  if not path.exists():
    raise CheckpointError(f"{path}: no such checkpoint")
  run_dir = checkpoint.run_dir_of(path)
  config = run_config.read_config(run_dir)
  cfg, agent = run_config.env_config_from(config), run_config.agent_from(config)
  if not hasattr(agent, "table"):
    raise CheckpointError(f"{path}: a {agent.name} run holds a network policy, not a Q-table")
  size = getattr(agent, "size", 1)
  if member is not None and not 0 <= member < size:
    raise CheckpointError(f"{path}: no member {member}; its population has "
                          + (f"members 0-{size - 1}" if size > 1 else "one table"))
  train, _, _, _ = checkpoint.restore(run_dir, checkpoint.step_named(path, run_dir))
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
  run_config.write_config(run_dir, run_config.config_dict(cfg, agent, backend="table",
                                                          num_envs=1, seed=0))
  train = train_tick.init_train_state(cfg, agent, jnp.zeros(2, jnp.uint32))
  train = train_tick.with_table(agent, train, jnp.asarray(q))
  stair = task.Stairs(*(jnp.zeros(1, t) for t in (jnp.int32, jnp.float32, jnp.float32,
                                                    jnp.int32, jnp.int32, jnp.int32)))
  env = task.init_env_state(stair, jnp.zeros((1, 3)))
  checkpoint.save(checkpoint.manager(run_dir), 0, train, env, {})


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
  run_dir = checkpoint.run_dir_of(path)
  _check_robot_config(path, run_config.read_config(run_dir)["env"]["world"]["robot"])


def read_policy_file(path: Path):
  """(kind, state spec, robot config, payload) of an exported policy file (`policy.save`):
  kind "table" with a `policy.SparseTable` of the file's visited rows, or another kind (a
  network's) with its arrays {name: array}, checked by `load_policy`."""
  import zipfile
  run_config.register_checks()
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
    run_dir = checkpoint.run_dir_of(path)
    st = run_config.env_config_from(run_config.read_config(run_dir)).state
    train, _, _, _ = checkpoint.restore(run_dir, checkpoint.step_named(path, run_dir))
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
  agent = run_config.agent_from(run_config.read_config(checkpoint.run_dir_of(path)))
  return None if hasattr(agent, "table") else agent


def _policy_from_arrays(arrays, st, path, cls):
  try:
    return cls.from_arrays(arrays, st, f"{path}: ")
  except ValueError as e:
    raise CheckpointError(str(e)) from None
