"""A training run recorded in its own directory (`runs`: config.json, episodes.csv,
heldout.csv, checkpoints, learning_curve.png), started or resumed from Python. `train.main`
turns its flags into these calls; the experiments call them directly.

  config = training_run.new_config(terrain="mix", state_spec="tuned", num_envs=4096)
  summary = training_run.start(Path("runs/mix"), config, training_run.Options(episodes=20000))
  summary = training_run.resume(Path("runs/mix"), training_run.Options(episodes=40000))

Bad input (a directory that holds something else, a checkpoint of another configuration) is
an `errors.InputError` of one line, raised before any file is touched.

Longer than the other modules (about 450 lines) for a reason: a run's config, its start or
resume and the loop that interleaves chunks, checkpoints, probes and validation are one
sequence, and what a resume must redo exactly (episodes.csv cut back, the probes' next
episodes, the deployed member) is decided in both halves; split, each would hold half of
that contract.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import time
import uuid
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from mjx_flipper import agents
from mjx_flipper.core import randomize, task, world
from mjx_flipper.core import spec as spec_lib
from mjx_flipper.io import errors, outdir
from mjx_flipper.training import (checkpoint, flags, heldout_probe, policy_files, run_config,
                                  runs, train_tick, trainer)
from mjx_flipper.training.backends import make_backend, pick_backend, pick_impl


@dataclasses.dataclass(frozen=True)
class Options:
  """How far a run trains and what it logs: what a resume may change."""

  episodes: int | None = 1000  # Until this many episodes completed (a chunk may pass it) ...
  steps: int | None = None  # ... or, if given, this many control ticks.
  checkpoint_every: int = 200  # Episodes between checkpoints (and one at the end).
  heldout_every: int = 200  # Episodes between held-out probes to heldout.csv (0: never).
  heldout_stairs: int = 8  # Held-out stairs per direction for that probe.
  # Most of the wall clock the probes may take. A probe costs the same at 16 worlds as at
  # 4096 (one episode of a few dozen worlds, latency-bound on a GPU: 6 s on an H200), so at
  # every 200 episodes they took 80 % of a 4096-world GPU run; a due probe now waits until
  # the probes so far are within this share of the call's wall clock (1: never waits).
  heldout_share: float = 0.25
  threads: int | None = None  # cpu backend threads (default all cores).
  progress: bool = True  # A progress bar on stderr.


class Summary(NamedTuple):
  out: Path
  episodes: int  # completed episodes of the run
  success_last100: float  # share of the last 100 episodes that reached the goal
  tips: int
  bad_resets: int
  env_steps_s: float  # physics steps of all envs per second of this call's training
  decisions_s: float  # (both per second of the wall clock less the held-out probes)
  wall_s: float
  interrupted: bool  # stopped by Ctrl-C after a checkpoint: `resume` continues it
  probe_s: float = 0.0  # of wall_s, the held-out probes'

  def line(self) -> str:
    return (f"done: {self.episodes} episodes, success rate (last 100) "
            f"{self.success_last100:.2f}, tipped {self.tips}, bad-state resets "
            f"{self.bad_resets}, {self.env_steps_s:,.0f} env-steps/s, {self.decisions_s:,.0f} "
            f"decisions/s, wall {self.wall_s:.1f} s"
            + (f" ({self.probe_s:.1f} s of it held-out probes)" if self.probe_s else "")
            + f" -> {self.out}")


def probe_due(episodes: int, next_probe: int, probe_s: float, wall_s: float,
              share: float) -> bool:
  """Whether the held-out probe runs after this chunk: `next_probe` episodes are done and the
  probes so far (`probe_s`) took at most `share` of the call's wall clock (`wall_s`)."""
  return episodes >= next_probe and probe_s <= share * wall_s


def env_config(terrain: str = "random", schedule: str = "paper",
               state_spec: str = "paper") -> task.EnvConfig:
  """The task of a run on a terrain family, a schedule and a state-spec preset (train's
  `--terrain`, `--schedule`, `--state-spec`)."""
  return task.EnvConfig(state=spec_lib.PRESETS[state_spec], schedule=schedule, terrain=terrain,
                        world=world.WorldConfig(n_boxes=randomize.n_boxes_for(terrain)))


def new_config(*, terrain: str = "random", schedule: str = "paper", state_spec: str = "paper",
               algorithm: str | None = None, preset: str = "paper", backend: str = "auto",
               physics_impl: str | None = "auto", num_envs: int = 64, seed: int = 0,
               devices: int | None = None, num_processes: int | None = None,
               init_from: Path | None = None, transfer_rate: float = 0.5,
               population: int = 1, validation_stairs: int = 8, validate_every: int = 2000,
               validation_stream: int | None = None,
               member_temperatures: list[float] | None = None, pbt: bool = False,
               options: Options = Options(),
               **variants) -> dict:
  """config.json of a new run: train's flags as keywords (`variants`: `flags.VARIANT_FLAGS`,
  e.g. epsilon=0.1, goal_bonus=10.0). The backend and impl are resolved here ("auto" -> the
  one this machine runs). `population` K > 1: K tables side by side, each on 1/K of the
  worlds (each at its own T of `member_temperatures`, if given), the member best on the
  validation stream (`validation_stairs` per cell, every `validate_every` episodes and at the
  end) deployed; `pbt`: population-based training at each validation but the last
  (`population.Population.exploit`)."""
  from mjx_flipper.evaluation import heldout
  cfg, agent = flags.agent_and_reward(env_config(terrain, schedule, state_spec), algorithm,
                                    preset, variants)
  stream = heldout.VALIDATION_STREAM if validation_stream is None else validation_stream
  if population > num_envs:
    raise errors.InputError(f"--population {population} needs at least one world per member; "
                            f"--num-envs is {num_envs}")
  if pbt and population == 1:
    raise errors.InputError("--pbt needs --population 2 or more")
  if stream == heldout.HELDOUT_STREAM:
    raise errors.InputError(f"--validation-stream {stream} is the held-out test suite's; the "
                            "suite chooses nothing, so pick another")
  if not hasattr(agent, "table") and init_from:
    raise errors.InputError(f"--init-from starts a table from a table (eq. 7); --algorithm "
                            f"{agent.name} has no table to start")
  if not hasattr(agent, "table") and ((devices or 1) > 1 or (num_processes or 1) > 1):
    raise errors.InputError(f"--algorithm {agent.name} trains on one device (its rollout is "
                            "per env); drop --devices / --num-processes")
  try:
    agent = agents.with_population(agent, population, member_temperatures)
  except ValueError as e:
    raise errors.InputError(str(e)) from None
  backend_name = pick_backend(backend)
  # The id its checkpoints carry, so that another run's copied in are refused. Several hosts
  # would each draw their own; their checkpoints go without one.
  run_id = uuid.uuid4().hex if jax.process_count() == 1 else None
  return run_config.config_dict(
      cfg, agent, preset, run_id=run_id, backend=backend_name, num_envs=num_envs, seed=seed,
      physics_impl=pick_impl(backend_name, physics_impl), devices=devices,
      num_processes=num_processes, state_spec=state_spec, episodes=options.episodes,
      steps=options.steps, checkpoint_every=options.checkpoint_every, threads=options.threads,
      heldout_every=options.heldout_every, heldout_stairs=options.heldout_stairs,
      heldout_share=options.heldout_share,
      init_from=str(Path(init_from).resolve()) if init_from else None,
      transfer_rate=transfer_rate if init_from else None, population=population,
      **({"validation_stairs": validation_stairs, "validate_every": validate_every,
          "validation_stream": stream, "pbt": pbt} if population > 1 else {}),
      **({"member_temperatures": list(member_temperatures)} if member_temperatures else {}))


def read(out: Path) -> dict:
  """A run dir's config.json, checked (`errors.InputError` names what is wrong), and its files."""
  if not out.is_dir():
    raise errors.InputError(f"--resume {out}: no such run directory")
  try:
    saved = run_config.read_config(out)  # Every field, as the flags would read it.
  except checkpoint.CheckpointError as e:
    raise errors.InputError(str(e)) from None
  runs.check_run_files(out)
  if saved["backend"] == "table":
    raise errors.InputError(f"--resume {out}: it holds a saved table, not a training run")
  if saved.get("num_processes") not in (None, jax.process_count()):
    raise errors.InputError(
        f"{out / 'config.json'}: bad field num_processes {saved.get('num_processes')!r}: this "
        f"is {jax.process_count()} process(es); pass --num-processes as the run did")
  return saved


def start(out: Path | None, config: dict, options: Options = Options(),
          primary: bool = True) -> Summary:
  """Trains a new run into `out` (created, or an empty dir; None: runs/<timestamp>) from
  `config` (`new_config`). `primary`: this process writes the run dir (multi-host: process 0;
  the others train their envs only)."""
  cfg, agent = run_config.env_config_from(config), run_config.agent_from(config)
  q_source = None
  if config.get("init_from"):
    try:
      q_source, source_spec = policy_files.load_q_table(Path(config["init_from"]))
    except checkpoint.CheckpointError as e:
      raise errors.InputError(str(e)) from None
    if source_spec != cfg.state:
      raise errors.InputError(f"{config['init_from']} has another state spec; cannot transfer")
  backend = _backend(config, cfg, agent, options)
  created = False
  if primary:
    out, created = runs.new_run_dir(out)
  else:
    out = out or Path("runs") / "multi-host"
    out.mkdir(parents=True, exist_ok=True)
  lock = outdir.lock(out, "train") if primary else None
  try:
    if primary and any(out.iterdir()):
      raise errors.InputError(f"another run started in {out} at the same time")
    return _record(out, config, cfg, backend, options, primary, False, q_source)
  except BaseException:
    if created and not (out / "config.json").exists():
      shutil.rmtree(out, ignore_errors=True)  # We made it and nothing of a run is in it.
    raise
  finally:
    if lock is not None:
      os.close(lock)


PROBE_OPTIONS = ("heldout_every", "heldout_stairs", "heldout_share")


def probe_options(saved: dict) -> dict:
  """The learning-curve probe's settings a run was started with (config.json; absent in runs
  from before they were saved: the defaults), so that a resume logs what the run would."""
  return {k: saved[k] for k in PROBE_OPTIONS if saved.get(k) is not None}


def resume(out: Path, options: Options | None = None, saved: dict | None = None) -> Summary:
  """Continues the run in `out` exactly where its last checkpoint left off (bit for bit), to
  `options` (default: where it was going, from its config.json); `saved`: its config as
  `read` returned it (read here if None)."""
  saved = saved if saved is not None else read(out)
  if options is None:
    options = Options(episodes=saved.get("episodes") or 1000, steps=saved.get("steps"),
                      checkpoint_every=saved.get("checkpoint_every") or 200,
                      threads=saved.get("threads"), **probe_options(saved))
  cfg, agent = run_config.env_config_from(saved), run_config.agent_from(saved)
  backend = _backend(saved, cfg, agent, options)
  lock = outdir.lock(out, "train")
  try:
    return _record(out, saved, cfg, backend, options, True, True, None)
  finally:
    os.close(lock)


def _backend(config: dict, cfg, agent, options: Options):
  if jax.process_count() > 1 and config["backend"] != "mjx":
    raise errors.InputError("multi-host training needs --backend mjx")
  return make_backend(cfg, config["backend"], config["num_envs"], options.threads,
                      config.get("devices"), config.get("physics_impl"), agent=agent)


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


def _record(out: Path, *args) -> Summary:
  try:
    return _train_into(out, *args)
  except OSError as e:
    line = flags.write_failure(e, out)
    if line is None:
      raise
    # Checkpoints are atomic and a resume redoes the episodes after the newest one.
    then = (f"; free space, then continue from its last checkpoint: python -m "
            f"mjx_flipper.train --resume {out}" if (out / "config.json").exists() else "")
    raise flags.WriteError(line + then) from None


def _train_into(out: Path, config: dict, cfg, backend, options: Options, primary: bool,
                resuming: bool, q_source) -> Summary:
  """Restores or starts the carry, trains it with `trainer.fit` while writing the run dir,
  saves the last checkpoint and the learning curve."""
  csv_path = out / "episodes.csv"
  num_envs = config["num_envs"]
  resume = resuming and checkpoint.latest_step(out) is not None
  if resuming and not resume:
    # A run killed before its first checkpoint has an empty checkpoints/ and starts over
    # (bit-identically); one whose checkpoints/ is gone would lose its history: refuse.
    done = "" if (out / "checkpoints").is_dir() else runs.history(out)
    if done:
      raise errors.InputError(f"--resume {out}: no checkpoint left, but {done} would be lost "
                              "by starting over; restore checkpoints/ or train into a new --out")
    print(f"{out}: no complete checkpoint yet; starting the run over from its saved config")

  if resume:
    try:
      train, env, physics, tick = checkpoint.restore(out, set_aside_damaged=True)
    except checkpoint.CheckpointError as e:
      raise errors.InputError(str(e))
    runs.check_checkpoint_matches(out, tick, train, env, num_envs, cfg, backend.agent)
    carry = backend.restore(jax.tree.map(jax.numpy.asarray, train),
                            jax.tree.map(jax.numpy.asarray, env), physics)
    runs.truncate_csv(csv_path, int(train.counters.episodes))
    for log in ("heldout.csv", "validation.csv"):
      runs.cut_after_episode(out / log, int(train.counters.episodes))
  else:
    carry = backend.init(jax.random.PRNGKey(config.get("seed", 0)))
    if q_source is not None:
      rate = config["transfer_rate"]
      carry = carry._replace(train=train_tick.transfer(
          backend.agent, carry.train, jax.numpy.asarray(q_source), rate))
      print(f"transfer: Q_t += {rate} * Q_s from {config['init_from']}")
    if primary:
      run_config.write_config(out, config)
      runs.truncate_csv(csv_path, 0)

  mgr = checkpoint.manager(out, writer=primary)  # After the restore: it may set steps aside.
  from tqdm import tqdm
  o = options
  done_eps = int(carry.train.counters.episodes)
  successes = list(np.genfromtxt(csv_path, delimiter=",", skip_header=1, usecols=7,
                                 ndmin=1)[-100:]) if done_eps else []
  bar = tqdm(total=o.steps or o.episodes, disable=not o.progress,
             initial=int(carry.train.counters.ticks) if o.steps else done_eps,
             unit="tick" if o.steps else "ep", dynamic_ncols=True)
  from mjx_flipper.evaluation import heldout
  probe = None
  member = getattr(backend.agent, "inner", backend.agent)  # What one table runs.
  if o.heldout_every > 0 and primary:
    # On the validation stream too: the test suite stays unseen until `eval` scores it.
    probe = heldout_probe.Probe(cfg, backend.name, o.heldout_stairs, threads=o.threads,
                          impl=getattr(backend, "impl", None), agent=member,
                          stream=config.get("validation_stream") or heldout.VALIDATION_STREAM)
    heldout_csv = out / "heldout.csv"
    if not resume:
      heldout_csv.write_text(runs.HELDOUT_HEADER + "\n")
  validation = None
  if member is not backend.agent:  # A population: every process scores it, so all deploy alike.
    validation = heldout_probe.Probe(cfg, backend.name, config["validation_stairs"],
                               threads=o.threads, impl=getattr(backend, "impl", None),
                               agent=backend.agent, stream=config["validation_stream"])
    validation_csv = out / "validation.csv"
    if primary and not resume:
      validation_csv.write_text(runs.VALIDATION_HEADER + "\n")
  steps_per_tick = num_envs * cfg.substeps
  decisions0 = int(carry.train.counters.decisions)
  stop = _StopOnCtrlC()
  after = lambda n, every: (n // every + 1) * every  # The next multiple of `every` past n.
  state = {"next_ckpt": after(done_eps, o.checkpoint_every), "successes": successes,
           "next_probe": after(done_eps, o.heldout_every) if probe is not None else None,
           "ticks": int(carry.train.counters.ticks), "probe_s": 0.0,
           "next_validation": after(done_eps, config.get("validate_every") or 10**12)}

  def validate(carry, episodes: int, last: bool):
    """Scores every member on the validation stream and deploys the best (ties: the lowest);
    with population-based training, before the last one, the worst take the best's table."""
    bar.set_description("validation")
    t0 = time.perf_counter()
    shares = validation.members_passed(carry.train.agent).mean(1)
    best = int(np.argmax(shares))
    state["probe_s"] += time.perf_counter() - t0
    bar.set_description(None)
    if primary:
      temps = backend.agent.member_temperatures(carry.train.agent)
      with validation_csv.open("a") as f:
        f.writelines(f"{episodes},{k},{v:.4f},{validation.n},{best},{t:.6g}\n"
                     for k, (v, t) in enumerate(zip(shares, temps)))
    bar.write(f"validation at {episodes} episodes: member {best} deployed ("
              + ", ".join(f"{v:.2f}" for v in shares) + f" of {validation.n} stairs)")
    old = carry.train.agent
    new = backend.agent.with_deployed(old, best)
    if config.get("pbt") and not last:
      new = backend.agent.exploit(new, shares)
      bar.write(f"population-based training: member(s) {backend.agent.worst(shares)} restart "
                f"from member {best}'s table")
    # Where the old state lives (sharded runs): the tick is compiled for that placement.
    new = jax.tree.map(lambda n, o: jax.device_put(n, o.sharding) if hasattr(o, "sharding")
                       else n, new, old)
    return carry._replace(train=carry.train._replace(agent=new))

  def on_chunk(carry, episodes, progress):
    if primary:
      count, succ = runs.write_episodes(csv_path, episodes, progress.episodes
                                        - int(np.sum(episodes.done)))
    else:
      count, succ = int(np.sum(episodes.done)), []
    state["successes"] = (state["successes"] + succ)[-100:]
    rate = progress.run_ticks * steps_per_tick / max(progress.wall_s - state["probe_s"], 1e-9)
    done_now = progress.ticks - state["ticks"] if o.steps else count
    # Envs finishing in the last tick may pass --episodes; the bar keeps its bar and counts them.
    bar.total = max(bar.total, bar.n + done_now)
    bar.update(done_now)
    state["ticks"] = progress.ticks
    bar.set_postfix(success=f"{np.mean(state['successes']) if state['successes'] else 0:.2f}",
                    steps_s=f"{rate:,.0f}")
    if probe is not None and probe_due(progress.episodes, state["next_probe"], state["probe_s"],
                                       progress.wall_s, o.heldout_share):
      bar.set_description("held-out probe")  # Seconds to a minute with learning off: say so.
      t0 = time.perf_counter()
      share = probe.agent_success(backend.agent, carry.train.agent)
      state["probe_s"] += time.perf_counter() - t0
      bar.set_description(None)
      with heldout_csv.open("a") as f:
        f.write(f"{progress.episodes},{share:.4f},{probe.n},{progress.wall_s:.1f}\n")
      state["next_probe"] = after(progress.episodes, o.heldout_every)
    last = progress.ticks >= o.steps if o.steps else progress.episodes >= o.episodes
    if validation is not None and (progress.episodes >= state["next_validation"] or last):
      carry = validate(carry, progress.episodes, last)
      state["next_validation"] = after(progress.episodes, config.get("validate_every") or 10**12)
    if progress.episodes >= state["next_ckpt"]:
      checkpoint.save(mgr, int(carry.train.counters.ticks), carry.train, carry.env,
                      backend.physics_state(carry), config.get("run_id"))
      state["next_ckpt"] = after(progress.episodes, o.checkpoint_every)
    return carry

  try:
    carry, progress = trainer.fit(backend, carry, None if o.steps else o.episodes, o.steps,
                                  on_chunk, lambda: stop.requested)
  finally:
    bar.close()
    stop.restore()
  if o.progress:
    print("saving the last checkpoint and learning_curve.png ...", flush=True)
  if mgr.latest_step() != int(carry.train.counters.ticks):  # The last chunk may have saved it.
    checkpoint.save(mgr, int(carry.train.counters.ticks), carry.train, carry.env,
                    backend.physics_state(carry), config.get("run_id"))
  mgr.close()
  if primary and not stop.requested:
    runs.plot_learning_curve(csv_path, out / "learning_curve.png",
                             cfg.block_episodes if cfg.schedule == "paper" else None,
                             out / "heldout.csv")
  t, wall = carry.train.counters, max(progress.wall_s - state["probe_s"], 1e-9)
  successes = state["successes"]
  return Summary(out, int(t.episodes), float(np.mean(successes)) if successes else 0.0,
                 int(t.tips), int(t.bad_resets), progress.run_ticks * steps_per_tick / wall,
                 (int(t.decisions) - decisions0) / wall, progress.wall_s, stop.requested,
                 state["probe_s"])
