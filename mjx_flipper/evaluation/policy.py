"""Policies and the controller that runs one in C MuJoCo: what eval, the held-out suite, drive,
the Gym env and export take.

A policy maps one world's `task.Observation` to a score per action (25,): a Q-table's row
(`Table`) or a network's logits (`Network`, exported by `agents.ppo`). Every caller picks the
action from the scores with one rule (`pick_action`): the highest, or a Boltzmann sample at
the policy's `temperature`. A policy saves itself as a small `.npz` (`save`) that
`training.policy_files.load_policy` reads back, as it reads a training run directory. An
agent that deploys no table names its policy's kind (`policy_kind`, a key of `KINDS`) and
exports its arrays; a plug-in adds its own kind to `KINDS` (a class with `from_arrays`, as
`Network`).

`Controller` takes its decisions with the learner's own rule (`task.tick`: every
`decision_distance` m of travel, after `decision_timeout` s, at a tip-over) and reads the
observation with the same `StateSpec` the run trained with.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Protocol

import jax.numpy as jnp
import numpy as np

import mjx_flipper
from mjx_flipper import agents
from mjx_flipper.agents import network
from mjx_flipper.core import measure, spec, task
from mjx_flipper.io import outdir
from mjx_flipper.physics import sim


class Policy(Protocol):
  kind: str  # "table" or "network": what a policy file holds.
  state_spec: spec.StateSpec
  temperature: float | None  # Of a Boltzmann sample (None: the paper's T).

  def scores(self, obs: task.Observation) -> np.ndarray:
    """(25,) the action scores for one world's observation (no leading axis)."""

  def arrays(self) -> dict[str, np.ndarray]:
    """What `save` stores beside the kind, spec and robot."""

  @classmethod
  def from_arrays(cls, arrays: dict, state_spec, where: str = "") -> "Policy":
    """The policy of `arrays()`; ValueError (prefixed `where`) if they do not make one."""


@dataclasses.dataclass
class Table:
  """A Q-table: (n_states, 25) values, or a `SparseTable` of its visited rows."""

  q: object
  state_spec: spec.StateSpec
  kind = "table"
  temperature = None

  def scores(self, obs) -> np.ndarray:
    s = int(obs.index)
    if not 0 <= s < self.q.shape[0]:  # -1 would read the last row of a dense table.
      raise ValueError(f"state {s} is outside the table's {self.q.shape[0]:,} states")
    return np.asarray(self.q[s])

  def arrays(self) -> dict[str, np.ndarray]:
    q = SparseTable.of(self.q)
    states = np.array(sorted(q.rows), np.int64)
    rows = np.array([q.rows[s] for s in states], np.float32).reshape(-1, spec.N_ACTIONS)
    return {"states": states, "rows": rows}

  @classmethod
  def from_arrays(cls, arrays: dict, state_spec, where: str = "") -> "Table":
    try:
      return cls(SparseTable(arrays["states"], arrays["rows"], state_spec.n_states),
                 state_spec)
    except KeyError:
      raise ValueError(f"{where}not a table policy (no states or rows)") from None


@dataclasses.dataclass
class Network:
  """A multilayer perceptron over the observation's continuous features (`agents.ppo`):
  `layers` [(W (in, out), b (out,)), ...], tanh between them, the last giving 25 logits of
  the features normalized by `mean` and `var` (F,). Runs in NumPy: no JAX on a robot."""

  layers: list
  mean: np.ndarray
  var: np.ndarray
  state_spec: spec.StateSpec
  kind = "network"
  temperature = 1.0  # A sample of the network's own softmax.

  def scores(self, obs) -> np.ndarray:
    x = network.normalized(network.features(obs, np, self.mean.shape[-1]), self.mean, self.var,
                           np)
    return network.forward(self.layers, x, np)

  def arrays(self) -> dict[str, np.ndarray]:
    out = {"mean": self.mean, "var": self.var}
    for i, (w, b) in enumerate(self.layers):
      out[f"w{i}"], out[f"b{i}"] = np.asarray(w, np.float32), np.asarray(b, np.float32)
    return out

  @classmethod
  def from_arrays(cls, arrays: dict, state_spec, where="") -> "Network":
    """The network of `arrays` (`arrays()`'s names); ValueError unless its layers chain from
    the features to the 25 actions with finite weights."""
    try:
      n = sum(1 for k in arrays if k.startswith("w"))
      layers = [(np.asarray(arrays[f"w{i}"], np.float32), np.asarray(arrays[f"b{i}"], np.float32))
                for i in range(n)]
      net = cls(layers, np.asarray(arrays["mean"], np.float32),
                np.asarray(arrays["var"], np.float32), state_spec)
    except (KeyError, ValueError, TypeError) as e:
      raise ValueError(f"{where}not a network policy ({type(e).__name__})") from None
    # Networks exported before the gyro rates were inputs read the features without them.
    width = net.mean.shape[0] if net.mean.ndim == 1 else -1
    ok = (width in (network.N_FEATURES, network.N_FEATURES_NO_RATES)
          and net.mean.shape == net.var.shape == (width,) and bool(layers))
    for w, b in layers:
      ok = ok and w.ndim == 2 and w.shape[0] == width and b.shape == (w.shape[1],)
      width = w.shape[1] if w.ndim == 2 else -1
    if not ok or width != spec.N_ACTIONS:
      raise ValueError(f"{where}its network does not map {network.N_FEATURES} or "
                       f"{network.N_FEATURES_NO_RATES} features to {spec.N_ACTIONS} actions")
    if not all(np.all(np.isfinite(x)) for x in net.arrays().values()) or np.any(net.var < 0):
      raise ValueError(f"{where}its network holds NaN, inf or a negative variance; not a "
                       "usable policy")
    return net


KINDS = {"table": Table, "network": Network}  # kind -> its class (plug-ins add theirs)


def save(policy: Policy, path: Path, robot: dict, source: str = "") -> None:
  """Writes `policy` as a new `.npz` at `path` (atomically; FileExistsError if one appears)."""
  with outdir.atomic(path, exclusive=True) as tmp, open(tmp, "wb") as f:
    np.savez_compressed(f, kind=policy.kind, spec=json.dumps(policy.state_spec.to_dict()),
                        robot=json.dumps(robot), source=source, **policy.arrays())


class SparseTable:
  """A Q-table of which only some rows are stored (an exported policy); others read zero.

  Indexed like the dense table by one state (`table[s] -> (25,)`), which is all a controller
  does.
  """

  def __init__(self, states: np.ndarray, rows: np.ndarray, n_states: int):
    self.rows = {int(s): r for s, r in zip(states, rows)}
    self.shape = (n_states, spec.N_ACTIONS)

  def __getitem__(self, s) -> np.ndarray:
    if not 0 <= int(s) < self.shape[0]:  # As a dense table would, not a silent zero row.
      raise IndexError(f"state {int(s)} is outside the table's {self.shape[0]:,} states")
    return self.rows.get(int(s), np.zeros(spec.N_ACTIONS, np.float32))

  def digest(self) -> str:
    """A hash of what the table does: its shape and its stored rows (SHA-256, hex)."""
    import hashlib
    h = hashlib.sha256(repr(self.shape).encode())
    for s in sorted(self.rows):
      h.update(np.int64(s).tobytes() + np.asarray(self.rows[s], np.float32).tobytes())
    return h.hexdigest()

  @classmethod
  def of(cls, q) -> "SparseTable":
    """`q` (n_states, 25) with its visited rows kept: what a worker or a list of tables needs
    of a 1 GiB `paper` table. A SparseTable is returned as it is."""
    if isinstance(q, cls):
      return q
    q = np.asarray(q)
    return cls(*visited_rows(q), q.shape[0])


def visited_rows(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  """(states (k,) int64, rows (k, 25)): the rows of `q` (n_states, 25) that learning touched;
  every other row is zero, which is what an unvisited state reads."""
  states = np.flatnonzero(np.any(q != 0, axis=1)).astype(np.int64)
  return states, q[states]


def pick_action(row, greedy: bool, rng, temperature: float | None = None) -> int:
  """The action from one row of scores (n_actions,): the highest value (ties: the first, as
  training's greedy mode) or a sample of eq. 2 at `temperature` (default the paper's T) from
  the NumPy Generator `rng`. The one rule of eval, drive and Gym."""
  row = np.asarray(row)
  if greedy:
    return int(np.argmax(row))
  t = agents.PRESETS["paper"].temperature if temperature is None else temperature
  # Eq. 2 in float64 from the row's best: values near float32's limit divided by T would
  # overflow to inf (and the probabilities to NaN) in the table's own float32.
  z = (row.astype(np.float64) - np.max(row)) / t
  p = np.exp(z)
  return int(rng.choice(len(row), p=p / p.sum()))


@dataclasses.dataclass
class Controller:
  """A policy driving the robot in C MuJoCo (`sim.CpuSim.run`): flipper targets per decision,
  the operator's constant speed and yaw rate."""

  policy: Policy
  cfg: task.EnvConfig = task.EnvConfig()
  greedy: bool = True
  seed: int = 0
  speed: float = mjx_flipper.DRIVE_SPEED
  yaw_rate: float = 0.0
  temperature: float | None = None  # Of the sample where not greedy (None: the policy's).

  def __post_init__(self):
    self.rng = np.random.default_rng(self.seed)
    self.cfg = dataclasses.replace(self.cfg, state=self.policy.state_spec)
    self.task = None
    self.front = self.rear = 0.0
    self.decisions: list[tuple[float, int, int]] = []  # (t, state, action)

  def pick(self, obs: task.Observation) -> int:
    t = self.policy.temperature if self.temperature is None else self.temperature
    return pick_action(self.policy.scores(obs), self.greedy, self.rng, t)

  def __call__(self, t: float, meas: measure.Measurement) -> sim.Command:
    # NumPy readings in, the task's state left where the jitted rule keeps it, and only the
    # decision flag (and at a decision the observation) read back: an eager JAX op, an index
    # into a device array or a state converted each tick costs a dispatch each (134x real
    # time on one core this way, 79x reading the state back, 15x with eager ops).
    batched = measure.Measurement(*(np.asarray(x, np.float32)[None] for x in meas))
    if self.task is None:  # At the reset: no decision yet, flippers to 0/0 for one tick.
      self.task = task.init_env_state(_NO_GOAL, jnp.asarray(batched.pos))
    else:
      # The task's own decision rule (`task.tick`); this controller has no stair, so only
      # tip-over and the time limit end its episode (the simulation stops at a goal).
      ts, tr = task.jit_tick(self.cfg, self.task, batched, _ONE_TRUE)
      if np.asarray(tr.decide)[0]:
        obs = task.Observation(*(np.asarray(x)[0] for x in tr.obs))
        a = self.pick(obs)
        self.decisions.append((t, int(obs.index), a))
        ts = task.jit_decide(ts, tr, batched, np.array([a], np.int32))
        n = len(spec.FLIPPER_ANGLES)
        self.front, self.rear = spec.FLIPPER_ANGLES[a // n], spec.FLIPPER_ANGLES[a % n]
      self.task = ts
    return sim.Command(self.front, self.rear, self.speed, self.yaw_rate)


def table_controller(q, state_spec, cfg: task.EnvConfig = task.EnvConfig(), **kw) -> Controller:
  """A `Controller` of the table `q` (n_states, 25) indexed by `state_spec`."""
  return Controller(Table(q, state_spec), cfg, **kw)


_ONE_TRUE = np.ones((1,), bool)
# NumPy, not jnp: importing this module must not start JAX's backend (a multi-host `train`
# calls `jax.distributed.initialize` after its imports).
_NO_GOAL = task.Stairs(np.array([2], np.int32), np.array([0.0], np.float32),
                       np.array([1e6], np.float32),  # Goal 1e6 m.
                       np.array([task.CLIMB], np.int32), np.array([0], np.int32),
                       np.array([0], np.int32))
