"""What every command line of the project shares: argparse types and one-line errors."""

from __future__ import annotations

import argparse
import dataclasses
import errno

from mjx_flipper.io import errors, plugins


class Parser(argparse.ArgumentParser):
  """argparse with one-line errors; plug-ins (`plugins`) are imported first, so the agents and
  terrains they register are among the flags' choices."""

  def __init__(self, *args, **kwargs):
    plugins.load()
    # A flag is spelled out: an abbreviation could pick a flag the command refuses to take.
    kwargs.setdefault("allow_abbrev", False)
    super().__init__(*args, **kwargs)

  def error(self, message):  # One clear line and exit 2, not the whole usage text.
    self.exit(2, f"{self.prog}: error: {message}\n")

  def _get_values(self, action, arg_strings):
    # argparse drops a value "--" (`--seed=--`) and hands the flag an empty list, unconverted.
    if arg_strings == ["--"] and action.option_strings and action.nargs not in (
        argparse.OPTIONAL, argparse.ZERO_OR_MORE, argparse.REMAINDER, argparse.PARSER):
      self.error(f"argument {'/'.join(action.option_strings)}: expected a value, got '--'")
    return super()._get_values(action, arg_strings)


# A write the machine refused, not the program: a full disk, a quota, a file-size limit, a
# read-only or failing disk. A command says so in one line; what it wrote before is kept.
WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS, errno.EIO})


def write_failure(e: BaseException, into) -> str | None:
  """"error: could not write FILE: REASON" when `e` is an OSError of a write the machine
  refused (`WRITE_ERRNOS`; FILE: `into`'s, when the error names none), else None."""
  if not (isinstance(e, OSError) and e.errno in WRITE_ERRNOS):
    return None
  return f"error: could not write {e.filename or f'into {into}'}: {e.strerror}"


class WriteError(Exception):
  """A file the machine would not let a command write (`WRITE_ERRNOS`): its one line says
  what is kept and how to go on."""


# MJX implementations the mjx backend runs (`auto`: warp on a GPU, jax elsewhere).
PHYSICS_IMPLS = ("auto", "warp", "jax")

def positive_int(text: str) -> int:
  """argparse type: a count (envs, episodes, seeds, frames per second)."""
  try:
    v = int(text)
  except ValueError:
    raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
  if v <= 0:
    raise argparse.ArgumentTypeError(f"expected a positive integer, got {v}")
  return v


def count(text: str) -> int:
  """argparse type: an integer 0 or more (0 switches the thing off)."""
  try:
    v = int(text)
  except ValueError:
    raise argparse.ArgumentTypeError(f"expected an integer 0 or more, got {text!r}") from None
  if v < 0:
    raise argparse.ArgumentTypeError(f"expected an integer 0 or more, got {v}")
  return v


MAX_SEED = 2**31 - 1  # JAX's PRNGKey takes a 32-bit seed without x64.
MAX_ENVS = 2**20  # A million worlds: beyond one GPU's memory (65,536 measured), a typo.


def at_most(most: int, why: str, least: int = 1):
  """argparse type: an integer in [least, most], `why` saying where the cap comes from."""
  def parse(text: str) -> int:
    v = positive_int(text) if least > 0 else count(text)
    if v > most:
      raise argparse.ArgumentTypeError(f"at most {most} ({why}), got {v}")
    return v
  return parse


# Counts of C or MJX rollouts a command runs one after another: past these a command runs for
# hours before its first line, which is a typo, not a study.
MAX_STAIRS_PER_CELL = 1000
MAX_REPEATS = 100


def suite_stairs(text: str) -> int:
  """argparse type: stairs per cell of the held-out test suite, at most the rows the
  validation stream keeps apart from it (`heldout.TEST_ROWS_KEPT_APART`)."""
  from mjx_flipper.evaluation import heldout  # Imports JAX: only when the flag is given.
  return at_most(heldout.TEST_ROWS_KEPT_APART, "the test suite's rows kept apart from the "
                 "validation stream")(text)


stairs_per_cell = at_most(MAX_STAIRS_PER_CELL, "stairs per cell, each a rollout")
repeats = at_most(MAX_REPEATS, "runs per cell, each a rollout")


def out_path(text: str):
  """argparse type: where a command writes; an empty one would be the current directory."""
  from pathlib import Path
  if not text.strip():
    raise argparse.ArgumentTypeError("an empty path would write into the current directory; "
                                     "name the output")
  if any(ord(c) < 32 for c in text):  # A newline would split every line that names it.
    raise argparse.ArgumentTypeError(f"{text!r} holds a control character; name the output "
                                     "without one")
  return Path(text)


def seed(text: str) -> int:
  """argparse type: a random seed in [0, 2**31)."""
  try:
    v = int(text)
  except ValueError:
    raise argparse.ArgumentTypeError(f"expected an integer seed, got {text!r}") from None
  if not 0 <= v <= MAX_SEED:
    raise argparse.ArgumentTypeError(f"seed must be in [0, {MAX_SEED}], got {v}")
  return v


def num_envs(text: str) -> int:
  """argparse type: worlds stepped at once, 1 .. MAX_ENVS."""
  v = positive_int(text)
  if v > MAX_ENVS:
    raise argparse.ArgumentTypeError(f"at most {MAX_ENVS:,} worlds, got {v:,}")
  return v


def host_port(text: str) -> str:
  """argparse type: HOST:PORT of a coordinator."""
  host, sep, port = text.rpartition(":")
  if not sep or not host or " " in host or not port.isdigit() or not 0 < int(port) < 65536:
    raise argparse.ArgumentTypeError(f"expected HOST:PORT (port 1-65535), got {text!r}")
  return text


def rate(text: str) -> float:
  """argparse type: a transfer rate tau in [0, 1]."""
  try:
    v = float(text)
  except ValueError:
    raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
  if not 0.0 <= v <= 1.0:
    raise argparse.ArgumentTypeError(f"transfer rate must be in [0, 1], got {v}")
  return v


def _number(text: str, lo: float, hi: float, what: str, open_lo: bool = False) -> float:
  try:
    v = float(text)
  except ValueError:
    raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
  if not (lo < v if open_lo else lo <= v) or not v <= hi:
    raise argparse.ArgumentTypeError(f"{what} must be in {'(' if open_lo else '['}{lo}, {hi}], "
                                     f"got {v}")
  return v


def flipper_angle(text: str) -> float:
  """argparse type: a flipper angle (deg) inside the robot's joint range."""
  from mjx_flipper.core import world
  lo, hi = world.DEFAULT_ROBOT.flipper_range_deg
  return _number(text, lo, hi, "flipper angle (deg)")


def share(text: str) -> float:
  """argparse type: a probability or learning rate in [0, 1]."""
  return _number(text, 0.0, 1.0, "value")


def physical(cls, field: str):
  """argparse type of a config field with a physical range (`cls.RANGES`): the flag takes
  what config.json may hold, one schema for both."""
  lo, hi, why = cls.RANGES[field]

  def check(text: str) -> float:
    return _number(text, lo, hi, f"{field} ({why})")
  check.__name__ = field
  return check


def temperature(text: str) -> float:
  """argparse type: a Boltzmann temperature, > 0."""
  return _number(text, 0.0, 1e6, "temperature", open_lo=True)


def bonus(text: str) -> float:
  """argparse type: an exploration bonus in Q's units, 0 to 100 (one penalty is -10)."""
  return _number(text, 0.0, 100.0, "bonus")


def learning_rate(text: str) -> float:
  """argparse type: an optimizer's step size in (0, 1]."""
  return _number(text, 0.0, 1.0, "learning rate", open_lo=True)


def temperatures(text: str) -> list[float]:
  """argparse type: comma-separated Boltzmann temperatures, e.g. "0.2,0.5,1,2"."""
  return [temperature(t) for t in text.split(",")]


def finite(text: str) -> float:
  """argparse type: any finite number."""
  return _number(text, -1e9, 1e9, "value")


def add_variant_flags(parser: argparse.ArgumentParser) -> None:
  """The agent / reward variant flags of train, the learning study and time_to_skill."""
  from mjx_flipper import agents  # Imports JAX: only the parsers that train need it.
  g = parser.add_argument_group("agent and reward variants (default: the paper's; see "
                                "experiments/learning_study.py)")
  g.add_argument("--algorithm", choices=agents.names(), default=None,
                 help=f"the learning agent (default {agents.DEFAULT}, the paper's); "
                 "expected-sarsa: the TD target's bootstrap is the mean of Q(s', .) under the "
                 "exploring policy")
  g.add_argument("--agent", choices=tuple(agents.PRESETS), default="paper",
                 help="paper: alpha 0.1, T 0.2 throughout; tuned (the deploy preset): alpha "
                 "0.1, T 1.0, the exploration study's choice; anneal: T 1.0 cooled to 0.05 "
                 "over the first 200 episodes; the flags below override it")
  g.add_argument("--alpha", type=share, default=None, help="learning rate (paper 0.1)")
  g.add_argument("--temperature", type=temperature, default=None,
                 help="Boltzmann temperature T (paper 0.2)")
  g.add_argument("--alpha-end", type=share, default=None,
                 help="anneal alpha linearly to this over --anneal-episodes")
  g.add_argument("--temperature-end", type=temperature, default=None,
                 help="anneal T linearly to this over --anneal-episodes")
  g.add_argument("--anneal-episodes", type=positive_int, default=None)
  g.add_argument("--epsilon", type=share, default=None,
                 help="share of decisions taken uniformly at random (paper 0)")
  g.add_argument("--count-bonus", type=bonus, default=None,
                 help="add c / sqrt(1 + visits of (s, a)) to Q in eq. 2's draw (paper 0)")
  g.add_argument("--duplicates", choices=agents.DUPLICATES, default=None,
                 help="envs sharing (s, a) in a tick: averaged (default) or as that many "
                 "updates in a row")
  g.add_argument("--learning-rate", type=learning_rate, default=None,
                 help="PPO: Adam's step size (default 3e-4)")
  g.add_argument("--horizon", type=at_most(4096, "decisions per env kept between updates"),
                 default=None, help="PPO: decisions per env between updates (default 16)")
  g.add_argument("--entropy-cost", type=share, default=None,
                 help="PPO: weight of the policy's entropy in its loss (default 0.01)")
  g.add_argument("--epochs", type=at_most(100, "passes over each rollout"), default=None,
                 help="PPO: passes over each rollout per update (default 4)")
  g.add_argument("--minibatches", type=at_most(4096, "minibatches per pass"), default=None,
                 help="PPO: gradient steps per pass over a rollout (default 4; at most one "
                 "per transition)")
  g.add_argument("--gyro-inputs", action="store_const", const=True, default=None,
                 help="PPO: the IMU gyro's roll and pitch rates as two more network inputs")
  g.add_argument("--goal-bonus", type=finite, default=None,
                 help="added to the reward of reaching the goal (paper 0; not paper-faithful)")


# Variant flags -> (section of config.json: the agent's config or the env's reward, field).
VARIANT_FLAGS = {"alpha": ("agent", "alpha"), "temperature": ("agent", "temperature"),
                 "alpha_end": ("agent", "alpha_end"),
                 "temperature_end": ("agent", "temperature_end"),
                 "anneal_episodes": ("agent", "anneal_episodes"),
                 "epsilon": ("agent", "epsilon"), "duplicates": ("agent", "duplicates"),
                 "count_bonus": ("agent", "count_bonus"),
                 "learning_rate": ("agent", "learning_rate"), "horizon": ("agent", "horizon"),
                 "entropy_cost": ("agent", "entropy_cost"), "epochs": ("agent", "epochs"),
                 "minibatches": ("agent", "minibatches"),
                 "gyro_inputs": ("agent", "gyro_inputs"),
                 "goal_bonus": ("reward", "goal_bonus")}


def variant_config(args, cfg):
  """`agent_and_reward` for the flags that were given."""
  given = {f: getattr(args, f) for f in VARIANT_FLAGS if getattr(args, f) is not None}
  return agent_and_reward(cfg, getattr(args, "algorithm", None), getattr(args, "agent", "paper"),
                          given)


def agent_and_reward(cfg, algorithm: str | None, preset: str, variants: dict):
  """(`cfg` with the reward variants, the agent `algorithm` (default the paper's) with the
  `preset` and the agent variants). `variants`: {VARIANT_FLAGS key: value}; `errors.InputError` names
  one the agent has no setting for."""
  from mjx_flipper import agents  # Imports JAX: only the commands that train need it.
  unknown = sorted(set(variants) - set(VARIANT_FLAGS))
  if unknown:
    raise errors.InputError(f"unknown variant {unknown[0]!r}; choose from "
                            f"{', '.join(VARIANT_FLAGS)}")
  given = {f: v for f, v in variants.items() if v is not None}
  if ("alpha_end" in given or "temperature_end" in given) and "anneal_episodes" not in given:
    raise errors.InputError("--alpha-end / --temperature-end need --anneal-episodes")
  q = {VARIANT_FLAGS[f][1]: v for f, v in given.items() if VARIANT_FLAGS[f][0] == "agent"}
  r = {VARIANT_FLAGS[f][1]: v for f, v in given.items() if VARIANT_FLAGS[f][0] == "reward"}
  name = algorithm or agents.DEFAULT
  if name not in agents.names() or preset not in agents.PRESETS:
    what, choices = (("agent", agents.names()) if name not in agents.names()
                     else ("agent preset", tuple(agents.PRESETS)))
    raise errors.InputError(f"unknown {what} {name if what == 'agent' else preset!r}; "
                            f"choose from {', '.join(choices)}")
  config_cls = agents.config_class(name)
  fields = {f.name for f in dataclasses.fields(config_cls)}
  bad = [f for f in given if VARIANT_FLAGS[f][0] == "agent" and VARIANT_FLAGS[f][1] not in fields]
  if bad or (preset != "paper" and not isinstance(agents.PRESETS[preset], config_cls)):
    flag = f"--{bad[0].replace('_', '-')}" if bad else f"--agent {preset}"
    raise errors.InputError(f"{flag} is not a setting of agent {name}")
  base = agents.PRESETS[preset] if isinstance(agents.PRESETS[preset], config_cls) \
      else config_cls()
  agent = agents.make(name, dataclasses.replace(base, **q))
  return dataclasses.replace(cfg, reward=dataclasses.replace(cfg.reward, **r)), agent
