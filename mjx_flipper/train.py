"""Train the flipper Q-table: `python -m mjx_flipper.train --help`.

The CLI: its flags, the checks a resume makes, the run's setup. The host loop is
`trainer.fit`; a run recorded in its directory (episodes.csv, the held-out probe,
checkpoints, the learning curve) is `training_run`, which this module calls with the flags.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mjx_flipper.core import spec as spec_lib
from mjx_flipper.training import flags
from mjx_flipper.training.backends import pick_backend, pick_impl
from mjx_flipper.io import errors


def parser() -> argparse.ArgumentParser:
  from mjx_flipper.core import randomize
  p = flags.Parser(prog="python -m mjx_flipper.train", description=__doc__.splitlines()[0])
  p.add_argument("--num-envs", type=flags.num_envs, default=64, help="worlds stepped in parallel")
  p.add_argument("--episodes", type=flags.positive_int, default=1000,
                 help="stop once at least this many episodes completed (paper: 1000); envs "
                 "that finish in the same tick all count, so a run may end a few past it")
  p.add_argument("--steps", type=flags.positive_int, default=None,
                 help="stop after this many control ticks (0.1 s each) instead")
  p.add_argument("--seed", type=flags.seed, default=0)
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
  p.add_argument("--physics-impl", choices=flags.PHYSICS_IMPLS, default="auto",
                 help="mjx backend: MJX-Warp or MJX-JAX (auto: warp on a GPU, jax on a CPU)")
  p.add_argument("--threads", type=flags.positive_int, default=None, help="cpu backend threads")
  p.add_argument("--devices", type=flags.positive_int, default=None,
                 help="mjx backend: shard the envs over this many devices (default: all)")
  p.add_argument("--coordinator", type=flags.host_port, default=None, metavar="HOST:PORT",
                 help="multi-host: jax.distributed coordinator address")
  p.add_argument("--num-processes", type=flags.positive_int, default=None)
  p.add_argument("--process-id", type=int, default=None)
  p.add_argument("--out", type=flags.out_path, default=None, help="output dir (default runs/<timestamp>)")
  p.add_argument("--resume", type=Path, default=None, metavar="DIR",
                 help="continue the run in DIR exactly where its last checkpoint left off")
  p.add_argument("--checkpoint-every", type=flags.positive_int, default=200, metavar="EPISODES",
                 help="checkpoint each time this many more episodes completed (and at the end)")
  p.add_argument("--init-from", type=Path, default=None, metavar="CKPT",
                 help="transfer RL (eq. 7): start from Q_t + tau * Q_s of this run's table")
  p.add_argument("--transfer-rate", type=flags.rate, default=0.5, metavar="TAU")
  p.add_argument("--heldout-every", type=flags.count, default=200, metavar="EPISODES",
                 help="log greedy success on stairs training never draws (the validation "
                 "stream, not the test suite) to heldout.csv each this many episodes (0: never)")
  p.add_argument("--heldout-stairs", type=flags.stairs_per_cell, default=8,
                 help="stairs per (family, direction) cell for that log")
  p.add_argument("--heldout-share", type=flags.share, default=0.25, metavar="F",
                 help="most of the wall clock those probes may take: a due probe waits until "
                 "the probes so far are within it (default 0.25; 1: every --heldout-every)")
  p.add_argument("--population", type=flags.positive_int, default=1, metavar="K",
                 help="train K tables side by side, each on 1/K of the worlds, and deploy "
                 "the one best on the validation stream (default 1: one table)")
  p.add_argument("--member-temperatures", type=flags.temperatures, default=None, metavar="T,T,..",
                 help="--population: each member's Boltzmann T (eq. 2), K values (default: "
                 "every member at --temperature)")
  p.add_argument("--validation-stairs", type=flags.stairs_per_cell, default=8,
                 help="--population: validation stairs per (family, direction) cell")
  p.add_argument("--validate-every", type=flags.count, default=2000, metavar="EPISODES",
                 help="--population: score the members each this many episodes to "
                 "validation.csv (0: at the end only; they are always scored at the end)")
  p.add_argument("--pbt", action="store_true",
                 help="--population: population-based training: at each validation but the "
                 "last, the worst quarter restart from the best member's table at its T times "
                 "0.8 or 1.25")
  p.add_argument("--validation-stream", type=flags.seed, default=None, metavar="SEED",
                 help="--population: the validation stairs' seed stream (default "
                 "heldout.VALIDATION_STREAM; never the held-out test suite's)")
  flags.add_variant_flags(p)
  p.add_argument("--no-progress", action="store_true", help="no progress bar")
  return p


# Flags whose value may change when a run is resumed; every other flag must match the run's.
RESUME_MAY_CHANGE = ("episodes", "steps", "checkpoint_every", "threads", "no_progress",
                     "heldout_every", "heldout_stairs", "heldout_share")
# Flags a resume ignores: where this process connects, not what was trained.
_NOT_IN_CONFIG = ("coordinator", "process_id")


def _explicit_flags(argv) -> set[str]:
  """The flags the user gave on the command line (not their defaults)."""
  p = parser()
  for action in p._actions:
    action.default = argparse.SUPPRESS
  return set(vars(p.parse_args(argv)))


@errors.one_line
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
  useless += [(flag, args.heldout_every == 0, f"--{flag.replace('_', '-')} needs "
               "--heldout-every above 0 (0 switches the learning-curve probe off)")
              for flag in ("heldout_stairs", "heldout_share")]
  useless += [(flag, args.population == 1 and not args.resume,
               f"--{flag.replace('_', '-')} needs --population 2 or more")
              for flag in ("validation_stairs", "validate_every", "validation_stream",
                           "member_temperatures", "pbt")]
  useless.append(("pbt", args.validate_every == 0, "--pbt acts at the validations before the "
                  "last; --validate-every 0 leaves none"))
  for flag, idle, message in useless:
    if flag in explicit and idle:
      print(f"error: {message}", file=sys.stderr)
      return 2
  try:
    return _train(args, explicit)
  except flags.WriteError as e:
    print(e, file=sys.stderr)
    return 2
  except KeyboardInterrupt:
    # Checkpoints are atomic and a resume redoes the episodes after the last one: nothing is
    # lost, so one line with the way back instead of a traceback.
    where = getattr(args, "run_dir", None)
    where = where if where is not None and (where / "config.json").exists() else None
    print("\ninterrupted" + (f"; continue with: python -m mjx_flipper.train --resume {where}"
                             if where else ""), file=sys.stderr)
    return 130


def _check_resume_flags(args, explicit: set[str], saved: dict) -> None:
  """Refuses a flag given with --resume whose value differs from the run's, naming it."""
  if "out" in explicit and args.out.resolve() != args.resume.resolve():
    raise errors.InputError("--resume continues a run in its own dir; drop --out")
  for flag in sorted(explicit - set(RESUME_MAY_CHANGE) - {"resume", "out", *_NOT_IN_CONFIG}):
    given = getattr(args, flag)
    if flag == "state_spec":
      same = spec_lib.PRESETS[given] == spec_lib.StateSpec.from_dict(saved["env"]["state"])
      was = saved.get("state_spec", "another spec")
    elif flag in ("terrain", "schedule"):
      was = saved["env"][flag]
      same = given == was
    elif flag == "devices" and saved.get("backend") == "cpu":
      raise errors.InputError(f"--resume {args.resume}: --devices shards the mjx backend's "
                              "worlds; this run uses cpu (MuJoCo C): drop it")
    elif flag == "backend":
      was, given = saved.get("backend"), pick_backend(given)
      same = given == was
    elif flag in flags.VARIANT_FLAGS:
      section, field = flags.VARIANT_FLAGS[flag]
      was = (saved["agent"]["config"] if section == "agent" else saved["env"][section]).get(field)
      same = given == was
    elif flag in ("agent", "algorithm"):
      was = saved["agent"].get("preset" if flag == "agent" else "name")
      same = given == was
    elif flag == "physics_impl":
      if saved.get("backend") == "cpu" and given != "auto":
        raise errors.InputError(f"--resume {args.resume}: --physics-impl {given} is for the "
                                "mjx backend; this run uses cpu (MuJoCo C): drop it")
      was, given = saved.get("physics_impl"), pick_impl(saved.get("backend"), given)
      same = given == was
    else:
      was = saved.get(flag)
      same = given == was
    if not same:
      raise errors.InputError(f"--resume {args.resume}: the run has {flag} {was!r}, not "
                              f"{given!r}; drop --{flag.replace('_', '-')} or start a new run")


def _train(args, explicit: set[str] = frozenset()) -> int:
  import jax

  from mjx_flipper.io import cache
  from mjx_flipper.training import run_config, training_run

  if args.coordinator or args.num_processes:
    if args.coordinator is None or args.num_processes is None or args.process_id is None:
      raise errors.InputError("multi-host needs --coordinator, --num-processes and --process-id")
    if not 0 <= args.process_id < args.num_processes:
      raise errors.InputError(f"--process-id must be in [0, {args.num_processes}), "
                       f"got {args.process_id}")
    # CPU devices talk over gloo (no effect on GPUs, which use NCCL). Set before any JAX call.
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(args.coordinator, args.num_processes, args.process_id)
  primary = jax.process_index() == 0  # Only one process writes the CSV, plots and config.
  cache.enable_jax_cache()

  # Everything is checked before any directory is made or touched.
  if args.resume:
    config = training_run.read(args.resume)
    _check_resume_flags(args, explicit, config)
    if not {"episodes", "steps"} & explicit:  # Where the run was going, unless told anew.
      args.episodes = config.get("episodes") or args.episodes
      args.steps = config.get("steps")
    if "checkpoint_every" not in explicit:
      args.checkpoint_every = config.get("checkpoint_every") or args.checkpoint_every
    for flag, value in training_run.probe_options(config).items():
      if flag not in explicit:  # The learning curve goes on as the run logged it.
        setattr(args, flag, value)
    args.backend, args.state_spec = config["backend"], config.get("state_spec", "(from checkpoint)")
  else:
    backend_name = pick_backend(args.backend)
    if backend_name == "cpu" and "physics_impl" in explicit and args.physics_impl != "auto":
      raise errors.InputError(f"--physics-impl {args.physics_impl} is for the mjx backend; this "
                              "run uses cpu (MuJoCo C): drop it or pass --backend mjx")
    if backend_name == "cpu" and "devices" in explicit:
      raise errors.InputError("--devices shards the mjx backend's worlds; this run uses cpu "
                              "(MuJoCo C, --threads sets its processes): drop it or pass --backend mjx")
    options = _options(args)
    config = training_run.new_config(
        terrain=args.terrain, schedule=args.schedule, state_spec=args.state_spec,
        algorithm=args.algorithm, preset=args.agent, backend=args.backend,
        physics_impl=args.physics_impl, num_envs=args.num_envs, seed=args.seed,
        devices=args.devices, num_processes=args.num_processes, init_from=args.init_from,
        transfer_rate=args.transfer_rate, population=args.population,
        validation_stairs=args.validation_stairs, validate_every=args.validate_every,
        validation_stream=args.validation_stream,
        member_temperatures=args.member_temperatures, pbt=args.pbt, options=options,
        **{f: getattr(args, f) for f in flags.VARIANT_FLAGS})
  cfg, agent = run_config.env_config_from(config), run_config.agent_from(config)
  impl = config.get("physics_impl")
  print(f"backend: {config['backend']} ({'picked automatically' if args.backend == 'auto' else 'asked'};"
        f" JAX on {jax.default_backend()}" + (f"; physics impl {impl}" if impl else "") + ")")
  print(f"state spec {args.state_spec}: " + (cfg.state.describe() if hasattr(agent, "table") else
        f"{cfg.state.n_states:,} states (a network reads the features, not the index)"))
  if config.get("population", 1) > 1:
    temps = config.get("member_temperatures")
    print(f"population of {config['population']}: each on {config['num_envs'] // config['population']}"
          f"+ worlds" + (f" at T {temps[0]} each" if temps and len(set(temps)) == 1
                         else f" at T {', '.join(map(str, temps))}" if temps else "")
          + f"; the best on {config['validation_stairs']} validation stairs per cell deployed")
  preset = f", {config['agent'].get('preset') or 'paper'} preset" if hasattr(agent, "table") else ""
  bonus = (f"; goal bonus {cfg.reward.goal_bonus} (not the paper's reward)"
           if cfg.reward.goal_bonus else "")
  print(f"agent {agent.name}{preset}: {agent.config.describe()}{bonus}")
  args.run_dir = args.resume or args.out  # For the line a Ctrl-C prints.
  if args.resume:
    summary = training_run.resume(args.resume, _options(args), config)
  else:
    summary = training_run.start(args.out, config, options, primary)
  if summary.interrupted:
    print(f"\ninterrupted; continue with: python -m mjx_flipper.train --resume {summary.out}",
          file=sys.stderr)
    return 130
  print(summary.line())
  return 0


def _options(args):
  from mjx_flipper.training import training_run
  return training_run.Options(
      episodes=args.episodes, steps=args.steps, checkpoint_every=args.checkpoint_every,
      heldout_every=args.heldout_every, heldout_stairs=args.heldout_stairs,
      heldout_share=args.heldout_share, threads=args.threads, progress=not args.no_progress)


if __name__ == "__main__":
  sys.exit(main())
