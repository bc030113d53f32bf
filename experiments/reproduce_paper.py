"""Reproduce the paper end to end over seeds: `python experiments/reproduce_paper.py [--quick]`.

Trains with the paper's settings (Table I schedule, alpha 0.1, gamma 0.9, T 0.2, the paper's
state spec) once per seed, evaluates each table on the single-step, multi-step and LiDAR
stairs, climb and descend, fixed 45 deg vs auto, and writes to --out:
  fig8_learning_curves.png   decisions per episode, mean and band over seeds, Table I blocks
  table2.md/.csv             success counts over seeds
  table3.md/.csv             E and V of omega, mean +- 95 % interval over seeds
  fig21_angular_velocity.png, fig22_distribution.png  (seed 0)
  REPORT.md                  our numbers beside the paper's claims
--quick: 2 seeds x 60 episodes x 8 envs (minutes on a 2-core CPU). Full: 5 seeds x 1000.
"""

from __future__ import annotations

import csv
from pathlib import Path

import _shared
import numpy as np

from mjx_flipper.io import errors, outdir
from mjx_flipper.training import flags  # noqa: E402

ENVS = ("single-step", "multi-step", "lidar")
DIRECTIONS = ("climb", "descend")
# The paper's Table II, as its text reports it: fixed flippers failed the single-step climb and
# the LiDAR climb (it overturned); the learned flippers succeeded everywhere.
PAPER_TABLE2 = {("single-step", "climb"): ("failed", "success"),
                ("single-step", "descend"): ("success", "success"),
                ("multi-step", "climb"): ("success", "success"),
                ("multi-step", "descend"): ("success", "success"),
                ("lidar", "climb"): ("failed", "success"),
                ("lidar", "descend"): ("success", "success")}


def fig8(run_dirs, path: Path, block: int = 100) -> None:
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  curves = []
  for d in run_dirs:
    rows = list(csv.DictReader((d / "episodes.csv").open()))
    dec = np.array([float(r["decisions"]) for r in rows])
    w = max(1, min(20, len(dec)))
    curves.append(np.convolve(dec, np.ones(w) / w, "valid"))
  n = min(len(c) for c in curves)
  stack = np.stack([c[:n] for c in curves])
  x = np.arange(n)
  fig, ax = plt.subplots(figsize=(8, 3.5))
  ax.plot(x, stack.mean(0), label=f"mean over {len(curves)} seeds")
  ax.fill_between(x, stack.min(0), stack.max(0), alpha=0.3, label="min-max band")
  for b in range(block, n, block):
    ax.axvline(b, color="grey", ls="--", lw=0.6)
  ax.set(xlabel="episode", ylabel="decisions per episode (moving avg)",
         title="Fig. 8: learning curves (dashed: Table I climb/descend blocks)")
  ax.legend()
  fig.tight_layout()
  fig.savefig(path, dpi=110)
  plt.close(fig)


def main(argv=None) -> int:
  p = flags.Parser()
  p.add_argument("--quick", action="store_true")
  p.add_argument("--seeds", type=_shared.positive_int, default=None)
  p.add_argument("--episodes", type=_shared.positive_int, default=None)
  p.add_argument("--num-envs", type=_shared.env_count, default=None)
  p.add_argument("--backend", default="auto", choices=("auto", "mjx", "cpu"))
  p.add_argument("--out", type=flags.out_path, default=Path("experiments/out/reproduce_paper"))
  a = p.parse_args(argv)
  outdir.claim(a.out, "experiments/reproduce_paper")  # Before any work; never a user's dir.
  seeds = a.seeds or (2 if a.quick else 5)
  episodes = a.episodes or (60 if a.quick else 1000)
  num_envs = a.num_envs or (8 if a.quick else 64)
  from mjx_flipper.evaluation import paper
  from mjx_flipper.training import checkpoint, policy_files
  run_dirs, runs = [], []
  for s in range(seeds):
    d = _shared.train_run(a.out / f"seed{s}", s, episodes, num_envs,
                          schedule="paper", backend=a.backend)
    run_dirs.append(d)
    table = policy_files.load_table(d)
    for r in paper.evaluate(ENVS, DIRECTIONS, ("fixed", "auto"), 1, table):
      r["train_seed"] = s
      runs.append(r)
  fig8(run_dirs, a.out / "fig8_learning_curves.png")
  t2, t3 = [], []
  for env in ENVS:
    for d in DIRECTIONS:
      cell = [r for r in runs if (r["env"], r["direction"]) == (env, d)]
      row2 = {"environment": env, "direction": d}
      row3 = dict(row2)
      for pol in ("fixed", "auto"):
        rs = [r for r in cell if r["policy"] == pol]
        ok = sum(r["success"] for r in rs)
        row2[pol] = f"{ok}/{len(rs)}"
        for m in ("E", "V"):
          mean, ci = _shared.mean_ci95([r[m] for r in rs])
          text = f"{mean:.2f} +- {ci:.2f}"
          row3[f"{m} {pol}"] = text if ok == len(rs) else f"({text})"
      row2["paper fixed"], row2["paper auto"] = PAPER_TABLE2[(env, d)]
      t2.append(row2)
      t3.append(row3)
  for name, rows in (("table2", t2), ("table3", t3)):
    (a.out / f"{name}.md").write_text(_shared.md_table(rows))
    with (a.out / f"{name}.csv").open("w", newline="") as f:
      w = csv.DictWriter(f, fieldnames=list(rows[0]))
      w.writeheader()
      w.writerows(rows)
  paper.plot([r for r in runs if r["train_seed"] == 0], a.out)
  agree = sum((r["fixed"].startswith(str(seeds)) == (r["paper fixed"] == "success")) and
              (r["auto"].startswith(str(seeds)) == (r["paper auto"] == "success")) for r in t2)
  report = [
      f"# Reproduction of the paper ({'quick' if a.quick else 'full'} mode)", "",
      f"{seeds} seeds x {episodes} episodes x {num_envs} envs, Table I schedule, paper spec. "
      "Success counts are over seeds (the fixed baseline is deterministic: every seed sees the "
      "same run).", "", "## Table II: ours beside the paper's", "", _shared.md_table(t2),
      f"Cells where all seeds agree with the paper's outcome for both policies: {agree} of "
      f"{len(t2)}.", "", "## Table III: E and V of omega (mean +- 95 % interval over seeds; "
      "failed in parentheses)", "", _shared.md_table(t3),
      "The paper reports lower E and V for the learned flippers than for fixed ones. Its exact "
      "values come from one Webots robot and are not comparable number for number with this "
      "MuJoCo crawler; compare the ordering (auto below fixed) cell by cell.", "",
      "Where we differ, the likely reasons: our LiDAR stair is a simulated scan of a 37 deg "
      "stair; our robot is the Absolem crawler (robot.py), whose fixed 45/45 pose has no rear "
      "support and rears on the building stair's first nosing, where the paper's Webots robot "
      "climbed (physics wins: README, 'What happens in a world'); and with the paper's 10.6 "
      "M-state table most states are visited rarely in 1000 episodes.", ""]
  (a.out / "REPORT.md").write_text("\n".join(report))
  print("\n".join(report))
  return 0


if __name__ == "__main__":
  errors.run(main)
