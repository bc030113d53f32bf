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
stairs both pass.
"""

from __future__ import annotations

import itertools
import multiprocessing
from pathlib import Path
from typing import NamedTuple

import numpy as np

from mjx_flipper.core import spec
from mjx_flipper.io import errors, outdir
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


def _ci95(k: int, n: int) -> float:
  """Half-width of the 95 % Wilson interval of k successes in n."""
  if n == 0:
    return float("nan")
  p, z = k / n, 1.96
  return float(z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n))


def _bins():
  return list(zip(RISE_BINS[:-1], RISE_BINS[1:]))


def best_pose(runs: list[dict]) -> tuple[str, int]:
  """(pose, passes) of the fixed pose of the action set that passes most of `runs` (ties:
  the first in `POSES` order)."""
  counts = [sum(r[p] for r in runs) for p in POSES]
  i = int(np.argmax(counts))
  return POSES[i], counts[i]


def _rate(runs, key) -> float | None:
  return round(sum(r[key] for r in runs) / len(runs), 3) if runs else None


def summary(runs: list[dict]) -> dict:
  """The suite's tables: {"cells": per family x direction x rise bin, "families": per
  family and all, "goals": the headline comparison, "smoothness": greedy vs the best single
  pose on the stairs both pass}. Rates are shares of the stairs in the row (numbers, to 3
  places)."""
  single, _ = best_pose(runs)
  fams = list(dict.fromkeys(r["family"] for r in runs))
  fam_best = {f: best_pose([r for r in runs if r["family"] == f])[0] for f in fams}
  cols = ("fixed45", "untrained", "single_pose", "family_pose", "greedy", "best_of_K", "oracle")

  def line(sub, **head):
    out = dict(head, stairs=len(sub))
    for c in cols:
      out[c] = _rate(sub, {"single_pose": single,
                           "family_pose": fam_best.get(head.get("family"), single)}.get(c, c))
    return out

  cell_rows = []
  for f, d in dict.fromkeys((r["family"], r["direction"]) for r in runs):
    for lo, hi in _bins():
      sub = [r for r in runs if r["family"] == f and r["direction"] == d
             and lo <= r["rise"] < hi]
      if sub:
        cell_rows.append(line(sub, family=f, direction=d, rise=f"{lo:.2f}-{hi:.2f}"))
  fam_rows = [line([r for r in runs if r["family"] == f], family=f, pose=fam_best[f])
              for f in fams]
  fam_rows.append(line(runs, family="all", pose=single))
  n, k = len(runs), sum(r["greedy"] for r in runs)
  oracle = sum(r["oracle"] for r in runs)
  singles = sum(r[single] for r in runs)
  per_family = {}
  for f in fams:
    sub = [r for r in runs if r["family"] == f]
    per_family[f] = dict(stairs=len(sub), greedy=sum(r["greedy"] for r in sub),
                         family_pose=fam_best[f], family_pose_passes=sum(r[fam_best[f]]
                                                                         for r in sub))
  goals = dict(stairs=n, greedy=round(k / n, 3), greedy_ci95=round(_ci95(k, n), 3),
               best_single_pose=single, best_single_pose_success=round(singles / n, 3),
               oracle=round(oracle / n, 3),
               greedy_over_oracle=round(k / oracle, 3) if oracle else float("nan"),
               per_family=per_family)
  both = [r for r in runs if r["greedy"] and r[single]]
  mean = lambda key: (round(float(np.nanmean([r[key] for r in both])), 3)
                      if both else float("nan"))
  smooth = dict(stairs=len(both), pose=single, greedy_E=mean("greedy:E"),
                pose_E=mean(f"{single}:E"), greedy_V=mean("greedy:V"), pose_V=mean(f"{single}:V"))
  return dict(cells=cell_rows, families=fam_rows, goals=goals, smoothness=smooth)


def read_runs(path: Path) -> list[dict]:
  """The rows `write` stored in `path` (a heldout_runs.csv), typed as `evaluate` returns them."""
  return _read_csv(path, "held-out runs")


def _read_csv(path: Path, what: str) -> list[dict]:
  import csv

  def typed(k, v):
    if k in ("family", "direction"):
      return v
    if k in ("n_steps", "seed"):
      return int(v)
    if k in ("rise", "tread") or k.endswith((":E", ":V")):
      return float(v)
    if v not in ("True", "False"):
      raise ValueError(f"column {k!r}: {v!r} is not True or False")
    return v == "True"
  try:
    with Path(path).open(newline="") as f:
      rows = list(csv.DictReader(f))
    if not rows or any(k not in rows[0] for k in ROW_FIELDS if k != "seed"):
      raise ValueError(f"no rows with the columns {', '.join(ROW_FIELDS)}")
    # Files written before terrain kinds hold stairs only: no seed column, seed 0.
    return [{"seed": 0, **{k: typed(k, v) for k, v in r.items()}} for r in rows]
  except (OSError, ValueError, TypeError, csv.Error) as e:
    raise errors.InputError(f"cannot read {what} {path}: {e}") from None


def _write_csv(rows: list[dict], path: Path) -> None:
  import csv
  with outdir.atomic(path) as tmp, tmp.open("w", newline="") as f:
    w = csv.DictWriter(f, fieldnames=list(rows[0]), lineterminator="\n")
    w.writeheader()
    w.writerows(rows)


def write_baselines(rows: list[Row], base: list[dict], path: Path) -> None:
  """Store a suite's `baselines` (with its rows) for the next table scored on it."""
  _write_csv([{**row._asdict(), **b} for row, b in zip(rows, base)], path)


def read_baselines(rows: list[Row], path: Path) -> list[dict] | None:
  """The baselines `write_baselines` stored for exactly these rows, else None."""
  if not Path(path).is_file():
    return None
  stored = _read_csv(path, "held-out baselines")
  if [Row(*(r[k] for k in ROW_FIELDS)) for r in stored] != rows:
    return None
  return [{k: v for k, v in r.items() if k not in ROW_FIELDS} for r in stored]


def md_table(rows: list[dict]) -> str:
  """A Markdown table of dict rows (columns: the first row's keys; rates to 2 places)."""
  cols = list(rows[0])
  md = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
  return "\n".join(md + ["| " + " | ".join(cell(r[c]) for c in cols) + " |" for r in rows])


def cell(value) -> str:
  """A table cell: a rate to 2 places, a missing one as "-", anything else as it is."""
  if value is None:
    return "-"
  return f"{value:.2f}" if isinstance(value, float) else str(value)


def shortfalls(goals: dict) -> list[str]:
  """One line for each place a fixed pose beats the table: the whole suite against the best
  single pose, and each family where the family's own best pose passes more than one stair
  in 20 more than the table."""
  n, lines = goals["stairs"], []
  single = round(goals["best_single_pose_success"] * n)
  if round(goals["greedy"] * n) < single:
    lines.append(f"the table passes {round(goals['greedy'] * n)} of {n} stairs, fewer than "
                 f"flippers held at {goals['best_single_pose']} ({single})")
  for f, v in goals["per_family"].items():
    if v["family_pose_passes"] - v["greedy"] > v["stairs"] / 20:
      lines.append(f"on {f} the table passes {v['greedy']} of {v['stairs']}, flippers held "
                   f"at {v['family_pose']} {v['family_pose_passes']}")
  return lines


SHORTFALL_ADVICE = ("retrain with a larger --population (the member best on the validation "
                    "stream is deployed) or more --episodes; where one family matters, train "
                    "on it (--terrain FAMILY)")


def report(summ: dict) -> str:
  """The summary as Markdown: headline, shortfalls against fixed poses, per family, per cell
  and rise bin, smoothness."""
  g, sm = summ["goals"], summ["smoothness"]
  short = shortfalls(g)
  warn = ("".join(f"\n**Below a fixed pose**: {line}" for line in short)
          + f"\n({SHORTFALL_ADVICE})\n" if short else "")
  fam = "; ".join(f"{f} {v['greedy']} vs {v['family_pose']} {v['family_pose_passes']} of "
                  f"{v['stairs']}" for f, v in g["per_family"].items())
  return (
      f"Held-out suite, {g['stairs']} stairs: greedy {g['greedy']:.2f} +- {g['greedy_ci95']:.2f}"
      f" (95 % Wilson); best single fixed pose {g['best_single_pose']} "
      f"{g['best_single_pose_success']:.2f}; oracle {g['oracle']:.2f}; greedy / oracle "
      f"{g['greedy_over_oracle']:.2f}\nPer family, greedy vs the family's own best pose "
      f"(stairs passed): {fam}\n{warn}\n"
      "Success per family (single_pose: the best single fixed pose over the whole suite; "
      "family_pose: each family's own best, named in `pose`)\n\n" + md_table(summ["families"])
      + "\n\nBy family, direction and rise (m)\n\n" + md_table(summ["cells"])
      + f"\n\nRide on the {sm['stairs']} stairs both greedy and {sm['pose']} pass (eqs. 8-10):"
      f" E {sm['greedy_E']} vs {sm['pose_E']} deg/s, V {sm['greedy_V']} vs {sm['pose_V']} "
      "(deg/s)^2\n")


def write(runs: list[dict], out: Path) -> str:
  """heldout_runs.csv, heldout.json and heldout.md into `out`; returns the Markdown."""
  import json
  out.mkdir(parents=True, exist_ok=True)
  _write_csv(runs, out / "heldout_runs.csv")
  summ = summary(runs)
  outdir.write_atomic(out / "heldout.json", json.dumps(summ, indent=2))
  text = report(summ)
  outdir.write_atomic(out / "heldout.md", text)
  return text

