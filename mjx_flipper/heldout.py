"""The held-out suite: random stairs training never sees, by slope, beside the baselines.

  python -m mjx_flipper.eval --envs heldout --checkpoint RUN [--heldout-stairs 40] [--tries 3]

Stairs come from the training distribution (rise U(0, 0.3) m, tread U(0.15, 0.2) m, 5 steps,
both directions) but from NumPy's generator seeded with (HELDOUT_STREAM, seed): training draws
its stairs in JAX from its own PRNG keys, so no held-out stair is a training stair by
construction. Each stair is run (C MuJoCo, all cores) by:

  fixed45      both pairs held at 45 deg (the paper's baseline)
  untrained    the all-zero table, greedy (ties take action 0: 40/40 everywhere)
  greedy       the learned table, highest Q
  best_of_K    the learned table, Boltzmann (T 0.2), passes if any of K tries passes
  oracle       passes if any of {25 fixed poses, the K Boltzmann tries, a scripted
               front-up / rear-push controller} passes: the climbable subset

Success on the climbable subset = greedy passes among the stairs the oracle passes.
"""

from __future__ import annotations

import itertools
import multiprocessing
from pathlib import Path

import numpy as np

HELDOUT_STREAM = 1_902_653  # NumPy seed-sequence entropy no training code uses.
SLOPE_BINS = (0.0, 20.0, 35.0, 45.0, 55.0, 64.0)  # deg; rise 0.3 / tread 0.15 is 63.4 deg.
POLICIES = ("fixed45", "untrained", "greedy", "best_of_K", "oracle")


def stairs(n_per_direction: int, seed: int = 0):
  """[(direction, rise, tread)] of the suite: n climbs then n descents."""
  from terrains import stairs as stairs_lib
  rng = np.random.default_rng([HELDOUT_STREAM, seed])
  rows = []
  for direction in ("climb", "descend"):
    for _ in range(n_per_direction):
      rows.append((direction, float(rng.uniform(*stairs_lib.RANDOM_RISE)),
                   float(rng.uniform(*stairs_lib.RANDOM_TREAD))))
  return rows


def stair_of(row):
  """The `terrains.stairs.Stair` of a suite row (direction, rise, tread)."""
  from terrains import stairs as stairs_lib
  direction, rise, tread = row
  return stairs_lib.stairs(stairs_lib.RANDOM_STEPS, rise, tread, direction)


def slope_deg(rise: float, tread: float) -> float:
  return float(np.degrees(np.arctan2(rise, tread)))


def _scripted(direction: str):
  """Front up when level, rear pushes when the nose is up (climb); front reaches down
  (descend). A hand-written controller: part of the oracle, not a baseline."""
  from mjx_flipper import sim

  def climb(t, meas):
    return sim.Command(0.0, -40.0) if meas.pitch >= 10.0 else sim.Command(20.0, 0.0)

  return climb if direction == "climb" else sim.fixed(-40.0, 0.0)


def passes(stair, controller) -> bool:
  """Whether `controller` drives the robot from the start to the goal of `stair` (C MuJoCo,
  the training episode's time limit) without tipping over."""
  from mjx_flipper import sim, task
  cfg = task.EnvConfig()
  cs = sim.CpuSim(stair)
  over = lambda m: cs.reached_goal(m) or sim.tipped(m, cfg.reward)
  cs.run(controller, cfg.episode_time, cfg.control_dt, stop=over)
  m = cs.measurement()
  return bool(cs.reached_goal(m) and not sim.tipped(m, cfg.reward))


_TABLE = {}


def _init_worker(table=None):
  _TABLE["table"] = table


def _pool(processes, initargs=()):
  """A spawned pool (a fork can deadlock the parent's JAX threads) whose workers keep JAX on
  the CPU: they run C MuJoCo and a few small decisions, and 16 of them must not each claim a
  GPU's memory. The variable is set only while the workers start (they read it at import)."""
  import os
  old = os.environ.get("JAX_PLATFORMS")
  os.environ["JAX_PLATFORMS"] = "cpu"
  try:
    pool = multiprocessing.get_context("spawn").Pool(processes, _init_worker, initargs)
  finally:
    if old is None:
      os.environ.pop("JAX_PLATFORMS")
    else:
      os.environ["JAX_PLATFORMS"] = old
  return pool


def run_stair(args) -> dict:
  """Every policy on one stair: {policy: passed}."""
  row, tries = args
  from mjx_flipper import checkpoint, policy, sim, spec
  stair, direction = stair_of(row), row[0]
  q, st = _TABLE["table"]
  # The untrained table without its 1 GiB: no stored rows, every row reads zero.
  untrained = checkpoint.SparseTable(np.zeros(0, np.int64), np.zeros((0, spec.N_ACTIONS)),
                                     st.n_states)
  out = {"fixed45": passes(stair, sim.fixed()),
         "untrained": passes(stair, policy.TableController(untrained, st)),
         "greedy": passes(stair, policy.TableController(q, st))}
  boltz = [passes(stair, policy.TableController(q, st, greedy=False, seed=k))
           for k in range(tries)]
  out["best_of_K"] = any(boltz)
  oracle = out["fixed45"] or out["untrained"] or out["greedy"] or out["best_of_K"]
  out["oracle"] = oracle or _passes_without_a_table(stair, direction)
  return out


def _passes_without_a_table(stair, direction: str) -> bool:
  """Whether the scripted controller or any of the 25 fixed poses passes `stair`."""
  from mjx_flipper import sim, spec
  if passes(stair, _scripted(direction)):
    return True
  return any(passes(stair, sim.fixed(front, rear))
             for front, rear in itertools.product(spec.FLIPPER_ANGLES, spec.FLIPPER_ANGLES))


def _climbable_row(row) -> bool:
  return _passes_without_a_table(stair_of(row), row[0])


def climbable(rows, processes: int | None = None) -> np.ndarray:
  """(n,) bool: which suite rows a fixed pose or the scripted controller passes (the oracle
  without a table's tries; for benchmarks that score many tables on one suite)."""
  with _pool(processes) as pool:
    return np.array(pool.map(_climbable_row, rows), bool)


def evaluate(table, n_per_direction: int, seed: int = 0, tries: int = 3,
             processes: int | None = None) -> list[dict]:
  """One row per stair: direction, rise, tread, slope and each policy's pass/fail."""
  from mjx_flipper import checkpoint
  q, st = table
  if not isinstance(q, checkpoint.SparseTable):  # Workers get the visited rows, not 1 GiB.
    q = np.asarray(q)
    visited = np.flatnonzero(np.any(q != 0, axis=1))
    q = checkpoint.SparseTable(visited, q[visited], st.n_states)
  import sys

  from tqdm import tqdm
  rows = stairs(n_per_direction, seed)
  n_procs = processes or multiprocessing.cpu_count()
  print(f"held-out suite: {len(rows)} stairs x {len(POLICIES)} policies on {n_procs} processes "
        "(C MuJoCo)", flush=True)
  with _pool(processes, ((q, st),)) as pool:
    # A bar where someone watches (minutes on 2 cores), nothing in logs and pipes.
    results = list(tqdm(pool.imap(run_stair, [(r, tries) for r in rows]), total=len(rows),
                        desc="held-out stairs", unit="stair", disable=not sys.stderr.isatty()))
  return [dict(direction=d, rise=round(r, 4), tread=round(t, 4), slope=round(slope_deg(r, t), 1),
               **res) for (d, r, t), res in zip(rows, results)]


def _ci95(k: int, n: int) -> float:
  """Half-width of the 95 % Wilson interval of k successes in n."""
  if n == 0:
    return float("nan")
  p, z = k / n, 1.96
  return float(z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n))


def summary(runs: list[dict]) -> list[dict]:
  """Success per slope bin and overall, per policy; greedy on the climbable subset."""
  bins = list(zip(SLOPE_BINS[:-1], SLOPE_BINS[1:]))
  out = []
  for name, (lo, hi) in [(f"{lo:.0f}-{hi:.0f} deg", (lo, hi)) for lo, hi in bins] + [
      ("all", (-1.0, 90.0))]:
    sub = [r for r in runs if lo <= r["slope"] < hi]
    row = {"slope": name, "stairs": len(sub)}
    for p in POLICIES:
      k = sum(r[p] for r in sub)
      row[p] = f"{k / len(sub):.2f}" if sub else "-"
    climbable = [r for r in sub if r["oracle"]]
    k = sum(r["greedy"] for r in climbable)
    row["greedy_on_climbable"] = (f"{k / len(climbable):.2f} ({len(climbable)})"
                                  if climbable else "-")
    if name == "all" and sub:
      row["ci95"] = f"+-{_ci95(sum(r['greedy'] for r in sub), len(sub)):.2f}"
    else:
      row["ci95"] = ""
    out.append(row)
  return out


def read_runs(path: Path) -> list[dict]:
  """The rows `write` stored in `path` (a heldout_runs.csv), typed as `evaluate` returns them."""
  import csv
  floats, bools = ("rise", "tread", "slope"), POLICIES
  try:
    with Path(path).open(newline="") as f:
      rows = list(csv.DictReader(f))
    return [{k: float(v) if k in floats else (v == "True") if k in bools else v
             for k, v in r.items()} for r in rows]
  except (OSError, ValueError, csv.Error) as e:
    raise SystemExit(f"error: cannot read held-out runs {path}: {e}") from None


def write(runs: list[dict], out: Path) -> str:
  """heldout.{csv,json,md} into `out`; returns the Markdown table."""
  import csv
  import json
  out.mkdir(parents=True, exist_ok=True)
  with (out / "heldout_runs.csv").open("w", newline="") as f:
    w = csv.DictWriter(f, fieldnames=list(runs[0]), lineterminator="\n")
    w.writeheader()
    w.writerows(runs)
  rows = summary(runs)
  (out / "heldout.json").write_text(json.dumps(rows, indent=2))
  cols = list(rows[0])
  md = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
  md += ["| " + " | ".join(str(r[c]) for c in cols) + " |" for r in rows]
  text = ("Held-out random stairs (success; greedy on the climbable subset with its size; "
          "ci95: Wilson half-width of greedy overall)\n\n" + "\n".join(md) + "\n")
  (out / "heldout.md").write_text(text)
  return text


class Probe:
  """Greedy success of a table on a small fixed held-out set, in the run's own backend with
  learning off: the learning curve `train` logs to heldout.csv."""

  def __init__(self, cfg, backend_name: str, n_per_direction: int, seed: int = 0,
               threads=None, impl=None):
    import dataclasses

    from mjx_flipper import backends, randomize
    self.rows = stairs(n_per_direction, seed)
    self.n = len(self.rows)
    self.cfg = dataclasses.replace(cfg, learn=False, greedy=True, schedule="mixed",
                                   terrain="random")
    self.stairs = randomize.stairs_of([stair_of(r) for r in self.rows])
    self.backend = backends.make_backend(self.cfg, backend_name, self.n, threads, 1, impl)

  def success(self, q) -> float:
    """Share of the held-out stairs whose first episode under greedy `q` succeeded."""
    return float(np.mean(self.passed(q)))

  def passed(self, q) -> np.ndarray:
    """(n,) bool: whether each held-out stair's first episode under greedy `q` succeeded."""
    import jax
    import jax.numpy as jnp
    carry = self.backend.init(jax.random.PRNGKey(0), self.stairs)
    # A copy: the backends donate their carry, which must not take the training table.
    q = jax.device_put(jnp.array(q, copy=True), carry.train.agent.q.sharding) \
        if hasattr(carry.train.agent.q, "sharding") else jnp.array(q, copy=True)
    carry = carry._replace(train=carry.train.with_q(q))
    first = np.full(self.n, -1)
    limit = int(self.cfg.episode_time / self.cfg.control_dt) + 2
    ticks = 0
    while (first < 0).any() and ticks < limit:
      carry, ep = self.backend.run(carry, 50)
      ticks += 50
      done, succ = np.asarray(ep.done), np.asarray(ep.success)
      for t in range(done.shape[0]):
        new = (first < 0) & done[t]
        first[new] = succ[t][new]
    return first == 1
