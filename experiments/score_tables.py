"""Score many trained policies (tables or PPO networks) alike: the held-out suite, a second held-out set, the LiDAR climb.

A seed study trains the same command several times and asks how far apart the tables land.
`eval --envs heldout` answers for one table and runs the suite's 28 table-free policies every
time (most of its cost); here they run once per set (`heldout*_baselines.csv` in `--out`)
and serve every table. Per table: the suite's greedy success and each family's passes, the
second set's passes (default: 20 `steep` stairs, 10 up and 10 down), and the greedy climbs of
the paper's LiDAR stair from `--lidar-starts` starts (start k > 0 is perturbed as `eval
--seeds`). Writes `OUT/<table>/heldout/` and `OUT/<table>/heldout_<family>/` (eval's
held-out reports) and `OUT/summary.tsv`, one row per table; a table already scored on the same
stairs in `--out` is reused. `--stream validation` scores the validation stream's stairs
instead (`OUT/<table>/validation/`, no second set or LiDAR climb): the stairs that may choose
between settings, where the test suite chooses nothing.

  python experiments/score_tables.py runs/seed0 runs/seed1 policy2.npz --out experiments/out/scores
"""

from __future__ import annotations

import csv
import multiprocessing
from pathlib import Path

import _shared  # noqa: F401  (puts the repo on sys.path)
import numpy as np

from mjx_flipper.evaluation import heldout, heldout_report, paper, policy
from mjx_flipper.io import errors, outdir
from mjx_flipper.training import checkpoint, flags, policy_files
from terrains import families

# Beside a table's stored runs: the digest of the table they are of (a name is not enough: a
# second table of the same name would be given the first one's scores).
TABLE_DIGEST = "table.sha256"
FIELDS = ("table", "heldout_stairs", "heldout_greedy", "best_single_pose", "oracle",
          "second_set", "second_greedy", "second_best_pose", "lidar_climbs")


def _suite(rows, out: Path, stem: str, table_dir: Path, table) -> list[dict]:
  """The suite's runs of `table`: stored ones when they are of these rows and this table (its
  digest, `TABLE_DIGEST` beside them), else scored now."""
  base_file = out / f"{stem}_baselines.csv"
  base = heldout_report.read_baselines(rows, base_file)
  if base is None:
    base = heldout.baselines(rows)
    heldout_report.write_baselines(rows, base, base_file)
  done, digest = table_dir / stem / "heldout_runs.csv", table_dir / stem / TABLE_DIGEST
  same_table = digest.is_file() and digest.read_text().strip() == _digest(table)
  if done.is_file() and same_table:
    runs = heldout_report.read_runs(done)
    if [heldout.Row(*(r[k] for k in heldout.ROW_FIELDS)) for r in runs] == rows:
      return runs
  runs = heldout.evaluate(table, rows, tries=3, base=base)
  digest.unlink(missing_ok=True)  # The runs and their table's digest are replaced together.
  heldout_report.write(runs, table_dir / stem)
  outdir.write_atomic(digest, _digest(table) + "\n")
  return runs


def _digest(pol) -> str:
  """The digest of a policy: a table's rows or a network's arrays, and the spec it reads."""
  import hashlib
  if pol.kind == "table":
    what = pol.q.digest()
  else:
    h = hashlib.sha256()
    for k, v in sorted(pol.arrays().items()):
      h.update(k.encode() + np.ascontiguousarray(v).tobytes())
    what = h.hexdigest()
  return hashlib.sha256((what + repr(pol.state_spec)).encode()).hexdigest()


def _lidar(args) -> bool:
  table, seed = args
  return paper.run_cell("lidar", "climb", "auto", seed, table)["success"]


def main() -> None:
  p = flags.Parser(description=__doc__.split("\n\n")[0])
  p.add_argument("tables", nargs="+", type=Path, help="training output dirs or policy .npz")
  p.add_argument("--heldout-stairs", type=flags.suite_stairs, default=10,
                 help="suite stairs per (family, direction) cell (default 10: 90 stairs)")
  p.add_argument("--heldout-families", nargs="+", choices=tuple(families.FAMILIES),
                 default=None, help="the suite's families (default: the six of the suite)")
  p.add_argument("--second", default="steep", choices=tuple(families.FAMILIES),
                 help="the second held-out set's family (default steep)")
  p.add_argument("--second-stairs", type=flags.at_most(heldout.TEST_ROWS_KEPT_APART, "the suite's rows kept apart", 0),
                 default=10,
                 help="its stairs per (family, direction) cell (default 10; 0: none)")
  p.add_argument("--lidar-starts", type=flags.at_most(flags.MAX_REPEATS, "climbs, each a rollout", 0),
                 default=3,
                 help="LiDAR climbs per table (0: none)")
  p.add_argument("--stream", choices=("test", "validation"), default="test",
                 help="the held-out test suite (default) or the validation stream's stairs")
  p.add_argument("--out", type=flags.out_path, default=Path("experiments/out/score_tables"))
  a = p.parse_args()
  validation = a.stream == "validation"
  if validation:  # Only the suite's own cells have a validation stream apart from the test's.
    a.second_stairs, a.lidar_starts = 0, 0
  names = [t.stem if t.suffix == ".npz" else t.name for t in a.tables]
  if len(set(names)) != len(names):
    p.error(f"two tables share a name: {names}")
  loaded = []
  for t in a.tables:  # Every table checked before any work or any write.
    try:
      pol = policy_files.load_policy(t)
      if pol.kind == "table":  # Not 1 GiB a `paper` table.
        pol = policy.Table(policy.SparseTable.of(pol.q), pol.state_spec)
      loaded.append(pol)
    except checkpoint.CheckpointError as e:
      p.error(str(e))
  outdir.claim(a.out, "experiments/score_tables")
  suite = heldout.stairs(a.heldout_stairs, seed=0,
                         names=a.heldout_families or heldout.SUITE_FAMILIES,
                         stream=heldout.VALIDATION_STREAM if validation else heldout.HELDOUT_STREAM)
  stem = "validation" if validation else "heldout"
  second = (heldout.stairs(a.second_stairs, seed=0, names=(a.second,))
            if a.second_stairs > 0 else [])
  rows = []
  for name, table in zip(names, loaded):
    tdir = a.out / name
    runs = _suite(suite, a.out, stem, tdir, table)
    goals = heldout_report.summary(runs)["goals"]
    row = dict(table=name, **{f"{stem}_stairs": len(runs), f"{stem}_greedy": goals["greedy"]},
               best_single_pose=f"{goals['best_single_pose']} {goals['best_single_pose_success']}",
               oracle=goals["oracle"])
    for fam, f in goals["per_family"].items():
      row[f"{fam}_passes"] = f"{f['greedy']}/{f['stairs']}"
    if second:
      sruns = _suite(second, a.out, f"heldout_{a.second}", tdir, table)
      sgoals = heldout_report.summary(sruns)["goals"]
      row.update(second_set=f"{a.second} ({len(sruns)})",
                 second_greedy=sum(r["greedy"] for r in sruns),
                 second_best_pose=f"{sgoals['best_single_pose']} "
                                  f"{round(sgoals['best_single_pose_success'] * len(sruns))}")
    if a.lidar_starts > 0:
      # The suite's own pool: spawned, JAX kept on the CPU, plug-in families known.
      with heldout.pool(min(a.lidar_starts, multiprocessing.cpu_count())) as w:
        climbs = w.map(_lidar, [(table, s) for s in range(a.lidar_starts)])
      row["lidar_climbs"] = f"{sum(climbs)}/{a.lidar_starts}"
    print("  ".join(f"{k}={v}" for k, v in row.items()), flush=True)
    rows.append(row)
  first = [f.replace("heldout", stem) for f in FIELDS]
  fields = first + sorted({k for r in rows for k in r} - set(first))
  with outdir.atomic(a.out / "summary.tsv") as tmp, tmp.open("w", newline="") as f:
    w = csv.DictWriter(f, fields, delimiter="\t", restval="")
    w.writeheader()
    w.writerows(rows)
  print(f"wrote {a.out / 'summary.tsv'}")


if __name__ == "__main__":
  errors.run(main)
