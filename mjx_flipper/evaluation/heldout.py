"""The held-out suite: stairs of every terrain family training never sees, by family,
direction and rise, beside every fixed pose.

  python -m mjx_flipper.eval --envs heldout --checkpoint RUN [--heldout-stairs 20] [--tries 3]

The suite has `n` stairs per (family, direction) cell of `SUITE_FAMILIES` (steps up, drops
down, kerbs, building stairs and the paper's random stairs both ways), drawn from NumPy's
generator seeded with (HELDOUT_STREAM, seed, family, direction): training draws its stairs
in JAX from its own PRNG keys, so no held-out stair is a training stair by construction, and
a cell's stairs do not depend on the other cells' sizes. Each stair is run (C MuJoCo, all
cores) by:

  every pose   the 25 fixed (front, rear) poses of the action set ("40/0", ...)
  fixed45      both pairs held at 45 deg (the paper's baseline)
  scripted     front up when level, rear pushes when the nose is up (climb); front down
  sequence     `capability.front_up_rear_push`: the scripted single-step climb
  untrained    the all-zero table, greedy (ties take action 0: 40/40 everywhere)
  greedy       the learned table, highest Q
  best_of_K    the learned table, Boltzmann (T 0.2), passes if any of K tries passes
  oracle       passes if any of the above passes: the climbable subset

The summary names the best single fixed pose over the whole suite (one pose for every
family: a robot with fixed flippers) and each family's own best pose, and compares the ride
(E and V of the pseudo angular velocity, eqs. 8-10) of greedy and the best single pose on the
stairs both pass (`heldout_report`, which also writes the suite's files).
"""

from __future__ import annotations

import itertools
import multiprocessing
from typing import NamedTuple

import numpy as np

from mjx_flipper.core import spec
from terrains import families as families_lib

HELDOUT_STREAM = 1_902_653  # NumPy seed-sequence entropy no training code uses.
# The validation stream's: stairs of the same families that may choose (a population's
# deployed member), drawn apart from the test suite, which chooses nothing.
VALIDATION_STREAM = 2_718_281
SUITE_FAMILIES = families_lib.SUITE
RISE_BINS = (0.0, 0.10, 0.20, 0.30, 0.40, 0.50)  # m; `steps` reaches 0.50 m.
POSES = tuple(f"{f:g}/{r:g}" for f, r in itertools.product(spec.FLIPPER_ANGLES,
                                                            spec.FLIPPER_ANGLES))
# Table-free policies: run once per suite (`baselines`) and reused for every table scored on it.
BASELINES = POSES + ("fixed45", "scripted", "sequence")
TABLE_POLICIES = ("untrained", "greedy", "best_of_K")
SMOOTHNESS = POSES + ("greedy",)  # The policies whose E and V of omega are kept.
ROW_FIELDS = ("family", "direction", "n_steps", "rise", "tread", "seed")


class Row(NamedTuple):
  """One held-out stair (or gap, ramp, rubble lane: `seed` places rubble)."""

  family: str
  direction: str
  n_steps: int
  rise: float
  tread: float
  seed: int = 0


def cells(names=SUITE_FAMILIES) -> list[tuple[str, str]]:
  """(family, direction) cells of the suite, in its order."""
  return [(f, d) for f in names for d in families_lib.FAMILIES[f].directions]


def stairs(n_per_cell: int, seed: int = 0, names=SUITE_FAMILIES,
           stream: int = HELDOUT_STREAM) -> list[Row]:
  """The suite's rows: `n_per_cell` stairs of each (family, direction) cell (`stream`:
  `VALIDATION_STREAM` for the validation stream's, which skips any stair of the test suite
  at seed 0 and up to `TEST_ROWS_KEPT_APART` per cell: rows are rounded to 0.1 mm, so a
  one-parameter family such as the ledges would otherwise repeat a test stair now and then)."""
  rows = []
  for family, direction in cells(names):
    taken = set() if stream == HELDOUT_STREAM else set(
        _cell_rows(family, direction, TEST_ROWS_KEPT_APART, 0, HELDOUT_STREAM))
    rows += _cell_rows(family, direction, n_per_cell, seed, stream, taken)
  return rows


# The test suite's first rows per cell, which the validation stream skips: a larger suite would
# share stairs with the stream that chose the table.
TEST_ROWS_KEPT_APART = 200


def _cell_rows(family, direction, n, seed, stream, taken=frozenset()) -> list[Row]:
  rng = np.random.default_rng([stream, seed, families_lib.stream_key(family),
                               ("climb", "descend").index(direction)])
  rows = []
  while len(rows) < n:
    s = families_lib.sample(family, rng, direction)
    row = Row(family, direction, s.n_steps, round(s.rise, 4), round(s.tread, 4), s.seed)
    if row not in taken:
      rows.append(row)
  return rows


def probe_families(terrain: str) -> tuple[str, ...]:
  """The suite families that measure a table trained on `terrain` while it trains: a mix's
  member families (for `mix`, the whole suite), the family itself, else the paper's random
  stairs."""
  if terrain in families_lib.names():
    return tuple(families_lib.members(terrain))
  return ("random",)


def stair_of(row: Row):
  """The `terrains.stairs.Stair` of a suite row."""
  from terrains import stairs as stairs_lib
  return stairs_lib.terrain(families_lib.FAMILIES[row.family].kind, row.n_steps, row.rise,
                            row.tread, row.direction, row.seed,
                            n_boxes=families_lib.n_boxes(row.family))


def _scripted(direction: str):
  """Front up when level, rear pushes when the nose is up (climb); front reaches down
  (descend). A hand-written controller: part of the oracle, not a baseline."""
  from mjx_flipper.physics import sim

  def climb(t, meas):
    return sim.Command(0.0, -40.0) if meas.pitch >= 10.0 else sim.Command(20.0, 0.0)

  return climb if direction == "climb" else sim.fixed(-40.0, 0.0)


def ride(stair, controller) -> tuple[bool, float, float]:
  """(passed, E, V): whether `controller` drives the robot from the start to the goal of
  `stair` (C MuJoCo, the training episode's time limit) without tipping over, and the E and V
  of its pseudo angular velocity (eqs. 8-10, deg/s and (deg/s)^2)."""
  from mjx_flipper.evaluation import rollout
  from mjx_flipper.physics import sim
  ep = rollout.episode(sim.CpuSim(stair), controller)
  return ep.success, ep.E, ep.V


def passes(stair, controller) -> bool:
  """Whether `controller` passes `stair` (see `ride`)."""
  return ride(stair, controller)[0]


def _controller(name: str, direction: str):
  from mjx_flipper.evaluation import capability
  from mjx_flipper.physics import sim
  if name == "fixed45":
    return sim.fixed()
  if name == "scripted":
    return _scripted(direction)
  if name == "sequence":
    return capability.front_up_rear_push() if direction == "climb" else sim.fixed(0.0, 0.0)
  front, rear = (float(v) for v in name.split("/"))
  return sim.fixed(front, rear)


def _record(out: dict, name: str, result) -> None:
  out[name] = result[0]
  if name in SMOOTHNESS:
    out[f"{name}:E"], out[f"{name}:V"] = round(result[1], 4), round(result[2], 4)


_TABLE = {}


def _init_worker(registered, table=None):
  # A spawned worker imports only the built-in families: the parent's plug-ins and script
  # registrations come with it, or a row of theirs is a KeyError there.
  families_lib.FAMILIES.update(registered[0])
  families_lib.MIXES.update(registered[1])
  _TABLE["table"] = table


def pool(processes=None, initargs=()):
  """A spawned pool (a fork can deadlock the parent's JAX threads) whose workers keep JAX on
  the CPU: they run C MuJoCo and a few small decisions, and 16 of them must not each claim a
  GPU's memory. The variable is set only while the workers start (they read it at import).
  The workers know every family registered here (`stair_of` works on their rows)."""
  import os
  old = os.environ.get("JAX_PLATFORMS")
  os.environ["JAX_PLATFORMS"] = "cpu"
  registered = (dict(families_lib.FAMILIES), dict(families_lib.MIXES))
  try:
    workers = multiprocessing.get_context("spawn").Pool(processes, _init_worker,
                                                        (registered, *initargs))
  finally:
    if old is None:
      os.environ.pop("JAX_PLATFORMS")
    else:
      os.environ["JAX_PLATFORMS"] = old
  return workers


def _baseline_row(row: Row) -> dict:
  stair, out = stair_of(row), {}
  for name in BASELINES:
    _record(out, name, ride(stair, _controller(name, row.direction)))
  return out


def _table_row(args) -> dict:
  """The learned policy on one stair: {policy: passed, "greedy:E": ..., ...}."""
  row, tries = args
  from mjx_flipper.evaluation import policy
  stair = stair_of(row)
  learned = _TABLE["table"]
  st = learned.state_spec
  # The untrained table without its 1 GiB: no stored rows, every row reads zero.
  untrained = policy.SparseTable(np.zeros(0, np.int64), np.zeros((0, spec.N_ACTIONS)),
                                     st.n_states)
  out = {}
  _record(out, "untrained", ride(stair, policy.table_controller(untrained, st)))
  _record(out, "greedy", ride(stair, policy.Controller(learned)))
  out["best_of_K"] = any(passes(stair, policy.Controller(learned, greedy=False, seed=k))
                         for k in range(tries))
  return out


def _run_pool(fn, jobs, processes, initargs, desc) -> list:
  import sys

  from tqdm import tqdm
  with pool(processes, initargs) as workers:
    # A bar where someone watches (minutes on 2 cores), nothing in logs and pipes.
    return list(tqdm(workers.imap(fn, jobs), total=len(jobs), desc=desc, unit="stair",
                     disable=not sys.stderr.isatty()))


def baselines(rows: list[Row], processes: int | None = None) -> list[dict]:
  """Every table-free policy (`BASELINES`) on each row: one dict per row, in order."""
  n_procs = processes or multiprocessing.cpu_count()
  print(f"held-out suite: {len(rows)} stairs x {len(BASELINES)} fixed and scripted policies "
        f"on {n_procs} processes (C MuJoCo)", flush=True)
  return _run_pool(_baseline_row, rows, processes, (), "held-out baselines")


def climbable(rows: list[Row], processes: int | None = None) -> np.ndarray:
  """(n,) bool: which rows a fixed pose or a scripted controller passes (the oracle without a
  table's tries; for benchmarks that score many tables on one suite)."""
  return np.array([any(b[p] for p in BASELINES) for b in baselines(rows, processes)], bool)


def evaluate(learned, rows: list[Row], tries: int = 3, processes: int | None = None,
             base: list[dict] | None = None) -> list[dict]:
  """One dict per stair: the row's fields, every policy's pass/fail (and E, V where kept)
  and the oracle. `learned`: a `policy.Policy`, or a (table, state spec) pair. `base`: the
  rows' `baselines`, when already run for this suite."""
  from mjx_flipper.evaluation import policy
  if isinstance(learned, tuple):
    learned = policy.Table(*learned)
  if learned.kind == "table":  # Workers get the visited rows, not 1 GiB.
    learned = policy.Table(policy.SparseTable.of(learned.q), learned.state_spec)
  if base is None:
    base = baselines(rows, processes)
  if len(base) != len(rows):
    raise ValueError(f"{len(base)} baseline rows for {len(rows)} stairs")
  print(f"held-out suite: {len(rows)} stairs x {2 + tries} runs of the {learned.kind}",
        flush=True)
  tab = _run_pool(_table_row, [(r, tries) for r in rows], processes, (learned,),
                  "held-out table")
  runs = []
  for row, b, t in zip(rows, base, tab):
    r = {**row._asdict(), **b, **t}
    r["oracle"] = any(r[p] for p in BASELINES + TABLE_POLICIES)
    runs.append(r)
  return runs
