"""Where does the learned table work? `python experiments/generalization_map.py [--quick]`.

Success (and mean omega) of fixed 45 deg vs auto flippers over a grid of rise x tread,
including stairs outside the training range (rise 0-0.3 m, tread 0.15-0.2 m), both
directions, and over scan-noise levels of the LiDAR stair (each noise level is rescanned and
reconstructed, then climbed). Writes grid.csv, lidar_noise.csv and heat-map PNGs to --out.
Each cell is one C MuJoCo run; the cells are independent and run on a thread pool.
"""

from __future__ import annotations

import csv
import os
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import _shared
import numpy as np

from mjx_flipper.io import errors, outdir
from mjx_flipper.training import flags  # noqa: E402


def _run_stair(stair, policy_name, table) -> dict:
  from mjx_flipper.evaluation import paper
  r = paper.run_cell("grid", stair.direction, policy_name, 0, table, stair=stair)
  return dict(success=int(r["success"]), mean_omega=round(r["E"], 3))


def _cell(args):
  rise, tread, direction, policy_name, table = args
  from terrains import stairs
  r = _run_stair(stairs.stairs(5, rise, tread, direction), policy_name, table)
  return dict(rise=rise, tread=tread, direction=direction, policy=policy_name, **r)


def _lidar_cell(args):
  noise, policy_name, table = args
  from terrains import lidar
  t = lidar.default_terrain(seed=1, range_noise=noise)
  n = t.stair.n_steps
  err = float(max(np.abs(t.rises[:n] - 0.19).max(), np.abs(t.treads[: n - 1] - 0.25).max()))
  r = _run_stair(t.stair, policy_name, table)
  return dict(range_noise=noise, policy=policy_name, reconstruction_error_m=round(err, 4),
              steps_found=n, **r)


def heatmaps(rows, rises, treads, out: Path) -> None:
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  for metric in ("success", "mean_omega"):
    fig, axes = plt.subplots(2, 2, figsize=(10, 7), squeeze=False)
    for i, d in enumerate(("climb", "descend")):
      for j, pol in enumerate(("fixed", "auto")):
        grid = np.full((len(rises), len(treads)), np.nan)
        for r in rows:
          if r["direction"] == d and r["policy"] == pol:
            grid[rises.index(r["rise"]), treads.index(r["tread"])] = r[metric]
        ax = axes[i, j]
        im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis",
                       extent=[treads[0], treads[-1], rises[0], rises[-1]])
        ax.add_patch(matplotlib.patches.Rectangle((0.15, 0.0), 0.05, 0.3, fill=False,
                                                  ec="red", lw=1.5))
        ax.set(title=f"{d}, {pol}", xlabel="tread (m)", ylabel="rise (m)")
        fig.colorbar(im, ax=ax)
    fig.suptitle(f"{metric} over rise x tread (red: training range)")
    fig.tight_layout()
    fig.savefig(out / f"map_{metric}.png", dpi=100)
    plt.close(fig)


def main(argv=None) -> int:
  p = flags.Parser()
  p.add_argument("--quick", action="store_true")
  p.add_argument("--checkpoint", type=Path, default=None,
                 help="table to map (default: train a short one into --out)")
  p.add_argument("--out", type=flags.out_path, default=Path("experiments/out/generalization_map"))
  a = p.parse_args(argv)
  from mjx_flipper.training import checkpoint, policy_files
  table = None
  if a.checkpoint is not None:  # A bad table is refused before --out is made.
    try:
      table = policy_files.load_table(a.checkpoint)
    except checkpoint.CheckpointError as e:
      print(f"error: {e}", file=sys.stderr)
      return 2
  outdir.claim(a.out, "experiments/generalization_map")
  if table is None:
    table = policy_files.load_table(_shared.train_run(a.out / "run", 0, 40 if a.quick else 1000,
                                                  8 if a.quick else 64, schedule="mixed"))
  rises = list(np.round(np.linspace(0.0, 0.35, 3 if a.quick else 8), 3))
  treads = list(np.round(np.linspace(0.12, 0.35, 3 if a.quick else 8), 3))
  cells = [(r, t, d, pol, table) for r in rises for t in treads for d in ("climb", "descend")
           for pol in ("fixed", "auto")]
  noises = [0.01, 0.05] if a.quick else [0.0, 0.01, 0.025, 0.05, 0.08]
  lcells = [(nz, pol, table) for nz in noises for pol in ("fixed", "auto")]
  # Threads, not processes: forking a process that runs JAX can deadlock; mj_step frees the GIL.
  with ThreadPoolExecutor(os.cpu_count()) as pool:
    rows = list(pool.map(_cell, cells))
    lrows = list(pool.map(_lidar_cell, lcells))
  for name, rs in (("grid.csv", rows), ("lidar_noise.csv", lrows)):
    with (a.out / name).open("w", newline="") as f:
      w = csv.DictWriter(f, fieldnames=list(rs[0]))
      w.writeheader()
      w.writerows(rs)
  heatmaps(rows, rises, treads, a.out)
  for pol in ("fixed", "auto"):
    s = [r["success"] for r in rows if r["policy"] == pol]
    print(f"{pol}: success {np.mean(s):.2f} over {len(s)} grid cells")
  print(_shared.md_table(lrows))
  return 0


if __name__ == "__main__":
  errors.run(main)
