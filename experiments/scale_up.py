"""What massive parallel training buys, and transfer RL to the LiDAR stair.

  python experiments/scale_up.py [--quick]

1. The paper-size run (1000 episodes) vs a scaled run (many envs, far more episodes), both
   evaluated on the three paper environments: success and E/V of omega.
2. Transfer RL (eq. 7, tau 0.5): the random-stairs table fine-tuned on the LiDAR stair vs a
   table trained on the LiDAR stair from scratch with the same budget, and the source alone,
   all evaluated on the LiDAR stair.
--quick runs it small on a 2-core CPU; the full mode is for the GPU (4096 envs).
"""

from __future__ import annotations

from pathlib import Path

import _shared

from mjx_flipper.io import errors, outdir
from mjx_flipper.training import flags  # noqa: E402


def summarize(label, runs):
  ok = sum(r["success"] for r in runs)
  e = [r["E"] for r in runs if r["success"]]
  mean_e, _ = _shared.mean_ci95(e)
  return {"table": label, "success": f"{ok}/{len(runs)}", "mean E (successful runs)":
          f"{mean_e:.2f}"}


def main(argv=None) -> int:
  p = flags.Parser()
  p.add_argument("--quick", action="store_true")
  p.add_argument("--backend", default="auto", choices=("auto", "mjx", "cpu"))
  p.add_argument("--out", type=flags.out_path, default=Path("experiments/out/scale_up"))
  p.add_argument("--scaled-envs", type=_shared.positive_int, default=None, help="default 32, full 4096")
  p.add_argument("--scaled-episodes", type=_shared.positive_int, default=None, help="default 240, full 50000")
  a = p.parse_args(argv)
  outdir.claim(a.out, "experiments/scale_up")  # Before any work; never a user's dir.
  from mjx_flipper.evaluation import paper
  from mjx_flipper.training import checkpoint, policy_files
  q = a.quick
  base = dict(backend=a.backend, schedule="mixed")
  paper_size = _shared.train_run(a.out / "paper_size", 0, 60 if q else 1000, 8 if q else 64, **base)
  scaled = _shared.train_run(a.out / "scaled", 0, a.scaled_episodes or (240 if q else 50000),
                             a.scaled_envs or (32 if q else 4096), **base)
  target_eps = 20 if q else 2000
  lidar = dict(base, terrain="lidar")
  scratch = _shared.train_run(a.out / "lidar_scratch", 1, target_eps, 8 if q else 256, **lidar)
  transfer = _shared.train_run(a.out / "lidar_transfer", 1, target_eps, 8 if q else 256,
                               init_from=scaled, transfer_rate=0.5, **lidar)
  envs, dirs = ("single-step", "multi-step", "lidar"), ("climb", "descend")
  rows = [summarize(f"{name} ({d.name})", paper.evaluate(envs, dirs, ("auto",), 1,
                                                            policy_files.load_table(d)))
          for name, d in (("paper-size", paper_size), ("scaled", scaled))]
  rows.append(summarize("fixed 45 deg", paper.evaluate(envs, dirs, ("fixed",), 1)))
  trows = [summarize(name, paper.evaluate(("lidar",), dirs, ("auto",), 2,
                                             policy_files.load_table(d)))
           for name, d in (("source only (random stairs)", scaled),
                           ("target only (LiDAR, scratch)", scratch),
                           ("transfer tau 0.5", transfer))]
  text = ("# Scale-up\n\n## Paper-size vs scaled training (3 paper environments x 2 directions)"
          "\n\n" + _shared.md_table(rows) + "\n## Transfer RL to the LiDAR stair (2 seeds x 2 "
          "directions)\n\n" + _shared.md_table(trows))
  (a.out / "REPORT.md").write_text(text)
  print(text)
  return 0


if __name__ == "__main__":
  errors.run(main)
