"""Orbax checkpoints of the whole training carry, beside the run's config.json (`run_config`).

Layout of a run directory:
  config.json          what was trained (env and state spec, agent name and config, backend,
                       envs, seed)
  checkpoints/<tick>/  orbax checkpoints; the newest two are kept, written atomically (orbax
                       writes a temporary directory and renames it when complete), so a crash
                       or a full disk mid-save leaves the previous checkpoint intact.
"""

from __future__ import annotations

import contextlib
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
from mjx_flipper.training import flags, train_tick
from mjx_flipper.training.run_config import (CheckpointError, agent_from, env_config_from,
                                             read_config)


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
  for (_, want), k in zip(paths, names):  # E.g. a network saved with other inputs.
    if tuple(np.shape(saved[k])) != tuple(want.shape):
      raise TypeError(f"its {k} is {tuple(np.shape(saved[k]))}, this agent keeps "
                      f"{tuple(want.shape)}")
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
