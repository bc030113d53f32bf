"""Train the flipper Q-table: `python -m mjx_flipper.train --help`.

The CLI: its flags, the checks a resume makes, the run's setup. The host loop is
`trainer.fit`; this module hands it a callback that writes finished episodes to
episodes.csv, draws the progress bar, runs the held-out probe and checkpoints. The run dir
and its logs are `runs`.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
from pathlib import Path

import numpy as np

from mjx_flipper import cli, outdir, runs, trainer
from mjx_flipper import spec as spec_lib
from mjx_flipper.backends import make_backend, pick_backend, pick_impl

def parser() -> argparse.ArgumentParser:
  from mjx_flipper import randomize
  p = cli.Parser(prog="python -m mjx_flipper.train", description=__doc__.splitlines()[0])
  p.add_argument("--num-envs", type=cli.num_envs, default=64, help="worlds stepped in parallel")
  p.add_argument("--episodes", type=cli.positive_int, default=1000,
                 help="stop once at least this many episodes completed (paper: 1000); envs "
                 "that finish in the same tick all count, so a run may end a few past it")
  p.add_argument("--steps", type=cli.positive_int, default=None,
                 help="stop after this many control ticks (0.1 s each) instead")
  p.add_argument("--seed", type=cli.seed, default=0)
  p.add_argument("--schedule", choices=randomize.SCHEDULES, default="paper",
                 help="paper: Table I climb/descend blocks of 100 episodes; mixed: per episode")
  p.add_argument("--terrain", choices=randomize.terrains(), default="random",
                 help="a terrain family drawn anew each episode (random: the paper's stairs; "
                 "steps, ledges, drops, kerbs, building; mix: all of them, for a table to deploy; "
                 "README 'Terrain families'), a preset stair, or the LiDAR stair")
  p.add_argument("--state-spec", choices=sorted(spec_lib.PRESETS), default="paper",
                 help="paper: all 12 rangefinders (1 GiB table); tiny: 2 rangefinders (1,296 "
                 "states); step: the front rays binned where a step shows (960 states); tuned: "
                 "the learning study's best (now step)")
  p.add_argument("--backend", choices=("auto", "mjx", "cpu"), default="auto",
                 help="auto: mjx when JAX sees a GPU/TPU, else cpu (MuJoCo C on all cores)")
  p.add_argument("--physics-impl", choices=cli.PHYSICS_IMPLS, default="auto",
                 help="mjx backend: MJX-Warp or MJX-JAX (auto: warp on a GPU, jax on a CPU)")
  p.add_argument("--threads", type=cli.positive_int, default=None, help="cpu backend threads")
  p.add_argument("--devices", type=cli.positive_int, default=None,
                 help="mjx backend: shard the envs over this many devices (default: all)")
  p.add_argument("--coordinator", type=cli.host_port, default=None, metavar="HOST:PORT",
                 help="multi-host: jax.distributed coordinator address")
  p.add_argument("--num-processes", type=cli.positive_int, default=None)
  p.add_argument("--process-id", type=int, default=None)
  p.add_argument("--out", type=Path, default=None, help="output dir (default runs/<timestamp>)")
  p.add_argument("--resume", type=Path, default=None, metavar="DIR",
                 help="continue the run in DIR exactly where its last checkpoint left off")
  p.add_argument("--checkpoint-every", type=cli.positive_int, default=200, metavar="EPISODES",
                 help="checkpoint each time this many more episodes completed (and at the end)")
  p.add_argument("--init-from", type=Path, default=None, metavar="CKPT",
                 help="transfer RL (eq. 7): start from Q_t + tau * Q_s of this run's table")
  p.add_argument("--transfer-rate", type=cli.rate, default=0.5, metavar="TAU")
  p.add_argument("--heldout-every", type=cli.count, default=200, metavar="EPISODES",
                 help="log greedy success on held-out stairs to heldout.csv each this many "
                 "episodes (0: never)")
  p.add_argument("--heldout-stairs", type=cli.positive_int, default=8,
                 help="held-out stairs per direction for that log")
  cli.add_variant_flags(p)
  p.add_argument("--no-progress", action="store_true", help="no progress bar")
  return p


# Flags whose value may change when a run is resumed; every other flag must match the run's.
RESUME_MAY_CHANGE = ("episodes", "steps", "checkpoint_every", "threads", "no_progress",
                     "heldout_every", "heldout_stairs")
# Flags a resume ignores: where this process connects, not what was trained.
_NOT_IN_CONFIG = ("coordinator", "process_id")


def _explicit_flags(argv) -> set[str]:
  """The flags the user gave on the command line (not their defaults)."""
  p = parser()
  for action in p._actions:
    action.default = argparse.SUPPRESS
  return set(vars(p.parse_args(argv)))


def main(argv=None) -> int:
  args = parser().parse_args(argv)
  if args.resume and args.init_from:
    print("error: --resume and --init-from exclude each other", file=sys.stderr)
    return 2
  explicit = _explicit_flags(argv)
  # Flags that would do nothing here are refused, not silently ignored.
  useless = [("transfer_rate", not args.init_from, "--transfer-rate needs --init-from"),
             ("process_id", not args.coordinator, "--process-id needs --coordinator and "
              "--num-processes")]
  for flag, idle, message in useless:
    if flag in explicit and idle:
      print(f"error: {message}", file=sys.stderr)
      return 2
  try:
    return _train(args, explicit)
  except SystemExit as e:
    if isinstance(e.code, str):
      print(e.code, file=sys.stderr)
      return 2
    raise
  except KeyboardInterrupt:
    # Checkpoints are atomic and a resume redoes the episodes after the last one: nothing is
    # lost, so one line with the way back instead of a traceback.
    where = getattr(args, "run_dir", None)
    where = where if where is not None and (where / "config.json").exists() else None
    print("\ninterrupted" + (f"; continue with: python -m mjx_flipper.train --resume {where}"
                             if where else ""), file=sys.stderr)
    return 130


# config.json's run fields that must be there (the rest may be null or absent: older runs).
_REQUIRED_RUN_FIELDS = ("num_envs", "backend")


def _check_saved_run(saved: dict, path: Path) -> None:
  """Refuses a config.json whose run fields the flags would refuse (the flags' own types and
  choices: one schema), naming the field."""
  from mjx_flipper import schema
  for field in _REQUIRED_RUN_FIELDS:
    if saved.get(field) is None:
      raise SystemExit(f"error: {path}: bad field {field}: missing")
  for action in parser()._actions:
    v = saved.get(action.dest)
    # The agent section is checked by `checkpoint.agent_from` (read_config).
    if v is None or action.dest in ("resume", "out", "init_from", "help", "agent", "algorithm"):
      continue
    try:
      if action.choices is not None:
        schema.one_of(action.choices)(v)
      elif action.type is not None:  # int("5.5") and int("True") fail as the flag would.
        schema.by_flag_type(action.type)(v)
    except ValueError as e:
      raise SystemExit(f"error: {path}: bad field {action.dest}: {e}") from None


def _check_resume_flags(args, explicit: set[str], saved: dict) -> None:
  """Refuses a flag given with --resume whose value differs from the run's, naming it."""
  if "out" in explicit and args.out.resolve() != args.resume.resolve():
    raise SystemExit("error: --resume continues a run in its own dir; drop --out")
  for flag in sorted(explicit - set(RESUME_MAY_CHANGE) - {"resume", "out", *_NOT_IN_CONFIG}):
    given = getattr(args, flag)
    if flag == "state_spec":
      same = spec_lib.PRESETS[given] == spec_lib.StateSpec.from_dict(saved["env"]["state"])
      was = saved.get("state_spec", "another spec")
    elif flag in ("terrain", "schedule"):
      was = saved["env"][flag]
      same = given == was
    elif flag == "backend":
      was, given = saved.get("backend"), pick_backend(given)
      same = given == was
    elif flag in cli.VARIANT_FLAGS:
      section, field = cli.VARIANT_FLAGS[flag]
      was = (saved["agent"]["config"] if section == "agent" else saved["env"][section]).get(field)
      same = given == was
    elif flag in ("agent", "algorithm"):
      was = saved["agent"].get("preset" if flag == "agent" else "name")
      same = given == was
    elif flag == "physics_impl":
      was, given = saved.get("physics_impl"), pick_impl(saved.get("backend"), given)
      same = given == was
    else:
      was = saved.get(flag)
      same = given == was
    if not same:
      raise SystemExit(f"error: --resume {args.resume}: the run has {flag} {was!r}, not "
                       f"{given!r}; drop --{flag.replace('_', '-')} or start a new run")


def _train(args, explicit: set[str] = frozenset()) -> int:
  import jax

  from mjx_flipper import cache, checkpoint, randomize, task, world

  if args.coordinator or args.num_processes:
    if args.coordinator is None or args.num_processes is None or args.process_id is None:
      raise SystemExit("error: multi-host needs --coordinator, --num-processes and --process-id")
    if not 0 <= args.process_id < args.num_processes:
      raise SystemExit(f"error: --process-id must be in [0, {args.num_processes}), "
                       f"got {args.process_id}")
    # CPU devices talk over gloo (no effect on GPUs, which use NCCL). Set before any JAX call.
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(args.coordinator, args.num_processes, args.process_id)
  primary = jax.process_index() == 0  # Only one process writes the CSV, plots and config.
  cache.enable_jax_cache()

  # Everything is checked before any directory is made or touched.
  saved = None
  if args.resume:
    if not args.resume.is_dir():
      raise SystemExit(f"error: --resume {args.resume}: no such run directory")
    try:
      saved = checkpoint.read_config(args.resume)
    except checkpoint.CheckpointError as e:
      raise SystemExit(f"error: {e}") from None
    _check_saved_run(saved, args.resume / "config.json")
    runs.check_run_files(args.resume)
    _check_resume_flags(args, explicit, saved)
    cfg, agent = checkpoint.env_config_from(saved), checkpoint.agent_from(saved)
    args.backend, args.num_envs = saved.get("backend", args.backend), saved["num_envs"]
    args.seed = saved.get("seed", args.seed)
    args.physics_impl = saved.get("physics_impl") or "auto"
    args.devices = saved.get("devices", args.devices)
    args.state_spec = saved.get("state_spec", "(from checkpoint)")
    args.agent = saved["agent"].get("preset") or "paper"
    if not {"episodes", "steps"} & explicit:  # Where the run was going, unless told anew.
      args.episodes = saved.get("episodes") or args.episodes
      args.steps = saved.get("steps")
    if "checkpoint_every" not in explicit:
      args.checkpoint_every = saved.get("checkpoint_every") or args.checkpoint_every
  else:
    cfg, agent = cli.variant_config(args, task.EnvConfig(
        state=spec_lib.PRESETS[args.state_spec], schedule=args.schedule, terrain=args.terrain,
        world=world.WorldConfig(n_boxes=randomize.n_boxes_for(args.terrain))))
  backend_name = pick_backend(args.backend)
  if backend_name == "cpu" and "physics_impl" in explicit and args.physics_impl != "auto":
    raise SystemExit(f"error: --physics-impl {args.physics_impl} is for the mjx backend; this "
                     "run uses cpu (MuJoCo C): drop it or pass --backend mjx")
  impl = pick_impl(backend_name, args.physics_impl)
  q_source = None
  if args.init_from:
    try:
      q_source, source_spec = checkpoint.load_q_table(args.init_from)
    except checkpoint.CheckpointError as e:
      raise SystemExit(f"error: {e}") from None
    if source_spec != cfg.state:
      raise SystemExit(f"error: {args.init_from} has another state spec; cannot transfer")
  config = saved or checkpoint.config_dict(
      cfg, agent, args.agent, backend=backend_name, num_envs=args.num_envs, seed=args.seed,
      physics_impl=impl, devices=args.devices, num_processes=args.num_processes,
      state_spec=args.state_spec, episodes=args.episodes, steps=args.steps, checkpoint_every=args.checkpoint_every,
      threads=args.threads,
      init_from=str(args.init_from.resolve()) if args.init_from else None,
      transfer_rate=args.transfer_rate if args.init_from else None)
  print(f"backend: {backend_name} ({'picked automatically' if args.backend == 'auto' else 'asked'};"
        f" JAX on {jax.default_backend()}" + (f"; physics impl {impl}" if impl else "") + ")")
  print(f"state spec {args.state_spec}: {cfg.state.describe()}")
  print(f"agent {agent.name}, {args.agent} preset: {agent.config.describe()}"
        + (f"; goal bonus {cfg.reward.goal_bonus} (not the paper's reward)"
           if cfg.reward.goal_bonus else ""))
  if jax.process_count() > 1 and backend_name != "mjx":
    raise SystemExit("error: multi-host training needs --backend mjx")
  backend = make_backend(cfg, backend_name, args.num_envs, args.threads, args.devices, impl,
                         agent=agent)

  created = False
  if args.resume:
    out = args.resume
  elif primary:
    out, created = runs.new_run_dir(args.out)
  else:
    out = args.out or Path("runs") / "multi-host"
    out.mkdir(parents=True, exist_ok=True)
  args.run_dir = out  # For the line a Ctrl-C prints.
  lock = outdir.lock(out, "train") if primary else None
  try:
    if primary and not args.resume and any(p.name != ".lock" for p in out.iterdir()):
      raise SystemExit(f"error: another run started in {out} at the same time")
    return _run(args, cfg, config, backend, out, primary, q_source)
  except BaseException:
    if created and not (out / "config.json").exists():
      shutil.rmtree(out, ignore_errors=True)  # We made it and nothing of a run is in it.
    raise
  finally:
    if lock is not None:
      os.close(lock)


class _StopOnCtrlC:
  """The first Ctrl-C asks the host loop to stop after the chunk it is in (then the run saves
  a checkpoint and says how to resume); a second one interrupts at once. A KeyboardInterrupt
  raised inside XLA's compile or the C backend's step threads could crash or hang the
  interpreter's shutdown (seen on a cold compile cache)."""

  def __init__(self):
    import signal
    import threading
    self.requested = False
    self._old = None
    if threading.current_thread() is threading.main_thread():
      self._old = signal.signal(signal.SIGINT, self._handle)

  def _handle(self, signum, frame):
    if self.requested:
      raise KeyboardInterrupt
    self.requested = True

  def restore(self) -> None:
    if self._old is not None:
      import signal
      signal.signal(signal.SIGINT, self._old)
      self._old = None


def _run(args, cfg, config, backend, out: Path, primary: bool, q_source) -> int:
  import jax

  from mjx_flipper import checkpoint, train_tick
  csv_path = out / "episodes.csv"
  resume = args.resume is not None and checkpoint.latest_step(out) is not None
  if args.resume and not resume:
    # A run killed before its first checkpoint has an empty checkpoints/ and starts over
    # (bit-identically); one whose checkpoints/ is gone would lose its history: refuse.
    done = "" if (out / "checkpoints").is_dir() else runs.history(out)
    if done:
      raise SystemExit(f"error: --resume {out}: no checkpoint left, but {done} would be lost "
                       "by starting over; restore checkpoints/ or train into a new --out")
    print(f"{out}: no complete checkpoint yet; starting the run over from its saved config")

  if resume:
    try:
      train, env, physics, tick = checkpoint.restore(out, set_aside_damaged=True)
    except checkpoint.CheckpointError as e:
      raise SystemExit(f"error: {e}")
    runs.check_checkpoint_matches(out, tick, train, env, args.num_envs, cfg, backend.agent)
    carry = backend.restore(jax.tree.map(jax.numpy.asarray, train),
                            jax.tree.map(jax.numpy.asarray, env), physics)
    runs.truncate_csv(csv_path, int(train.counters.episodes))
  else:
    carry = backend.init(jax.random.PRNGKey(args.seed))
    if q_source is not None:
      train = train_tick.transfer(backend.agent, carry.train, jax.numpy.asarray(q_source),
                                  args.transfer_rate)
      carry = carry._replace(train=train)
      print(f"transfer: Q_t += {args.transfer_rate} * Q_s from {args.init_from}")
    if primary:
      checkpoint.write_config(out, config)
      runs.truncate_csv(csv_path, 0)

  mgr = checkpoint.manager(out)  # After the restore: it may have set damaged steps aside.
  from tqdm import tqdm
  done_eps = int(carry.train.counters.episodes)
  successes = list(np.genfromtxt(csv_path, delimiter=",", skip_header=1, usecols=7,
                                 ndmin=1)[-100:]) if done_eps else []
  bar = tqdm(total=args.steps or args.episodes, disable=args.no_progress,
             initial=int(carry.train.counters.ticks) if args.steps else done_eps,
             unit="tick" if args.steps else "ep", dynamic_ncols=True)
  next_ckpt = (done_eps // args.checkpoint_every + 1) * args.checkpoint_every
  probe = None
  if args.heldout_every > 0 and primary:
    from mjx_flipper import heldout
    probe = heldout.Probe(cfg, backend.name, args.heldout_stairs, threads=args.threads,
                          impl=getattr(backend, "impl", None), agent=backend.agent)
    next_probe = (done_eps // args.heldout_every + 1) * args.heldout_every
    heldout_csv = out / "heldout.csv"
    if not resume:
      heldout_csv.write_text(runs.HELDOUT_HEADER + "\n")
  steps_per_tick = args.num_envs * cfg.substeps
  decisions0 = int(carry.train.counters.decisions)
  stop = _StopOnCtrlC()
  state = {"next_ckpt": next_ckpt, "next_probe": next_probe if probe is not None else None,
           "successes": successes, "ticks": int(carry.train.counters.ticks)}

  def on_chunk(carry, episodes, progress):
    if primary:
      count, succ = runs.write_episodes(csv_path, episodes, progress.episodes
                                        - int(np.sum(episodes.done)))
    else:
      count, succ = int(np.sum(episodes.done)), []
    state["successes"] = (state["successes"] + succ)[-100:]
    rate = progress.run_ticks * steps_per_tick / progress.wall_s
    bar.update(progress.ticks - state["ticks"] if args.steps else count)
    state["ticks"] = progress.ticks
    bar.set_postfix(success=f"{np.mean(state['successes']) if state['successes'] else 0:.2f}",
                    steps_s=f"{rate:,.0f}")
    if probe is not None and progress.episodes >= state["next_probe"]:
      bar.set_description("held-out probe")  # Seconds to a minute with learning off: say so.
      share = probe.success(backend.agent.table(carry.train.agent))
      bar.set_description(None)
      with heldout_csv.open("a") as f:
        f.write(f"{progress.episodes},{share:.4f},{probe.n},{progress.wall_s:.1f}\n")
      state["next_probe"] = (progress.episodes // args.heldout_every + 1) * args.heldout_every
    if progress.episodes >= state["next_ckpt"]:
      checkpoint.save(mgr, int(carry.train.counters.ticks), carry.train, carry.env,
                      backend.physics_state(carry))
      state["next_ckpt"] = (progress.episodes // args.checkpoint_every + 1) * args.checkpoint_every

  carry, progress = trainer.fit(backend, carry, None if args.steps else args.episodes,
                                args.steps, on_chunk, lambda: stop.requested)
  successes, run_ticks = state["successes"], progress.run_ticks
  bar.close()
  stop.restore()
  wall = progress.wall_s
  if not args.no_progress:
    print("saving the last checkpoint and learning_curve.png ...", flush=True)
  if mgr.latest_step() != int(carry.train.counters.ticks):  # The last chunk may have saved it already.
    checkpoint.save(mgr, int(carry.train.counters.ticks), carry.train, carry.env,
                    backend.physics_state(carry))
  mgr.close()
  if stop.requested:
    print(f"\ninterrupted; continue with: python -m mjx_flipper.train --resume {out}",
          file=sys.stderr)
    return 130
  if primary:
    runs.plot_learning_curve(csv_path, out / "learning_curve.png",
                        cfg.block_episodes if cfg.schedule == "paper" else None,
                        out / "heldout.csv")
  t = carry.train.counters
  print(f"done: {int(t.episodes)} episodes, success rate (last 100) "
        f"{np.mean(successes) if successes else 0:.2f}, tipped {int(t.tips)}, "
        f"bad-state resets {int(t.bad_resets)}, "
        f"{run_ticks * steps_per_tick / max(wall, 1e-9):,.0f} env-steps/s, "
        f"{(int(t.decisions) - decisions0) / max(wall, 1e-9):,.0f} "
        f"decisions/s, wall {wall:.1f} s -> {out}")
  return 0


if __name__ == "__main__":
  sys.exit(main())
