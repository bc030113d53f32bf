"""What learns: train state-spec, exploration, learning-rate, batch-update and reward variants,
rank them on the held-out suite.

  python experiments/learning_study.py --quick          # minutes on a 2-core CPU
  python experiments/learning_study.py --backend mjx    # on a GPU: 4096 worlds per variant

Each variant trains from the same seed for the same number of episodes (the physics per
episode is the same for every spec; the table update is under 1 % of a tick), logging
held-out greedy success to its heldout.csv; then every table runs the held-out suite
(`mjx_flipper.heldout`: random stairs of the training distribution from a stream training
never draws, both directions) and the variants are ranked by greedy success on the
climbable subset (stairs the oracle passes). Writes to --out: study.md / study.csv (one row
per variant, with the fixed 45 deg and untrained baselines beside it), success_vs_time.png
(held-out greedy success against training wall-clock, per variant) and each variant's run.
A variant already trained and scored in --out is reused, so the study can be extended or
rerun after an interruption.
"""

from __future__ import annotations

import csv
import time
from pathlib import Path

import _shared
from mjx_flipper import cli, outdir  # noqa: E402

# name -> extra train flags for a run of `episodes` episodes. All but the goal-bonus variant
# keep the paper's reward (eqs. 3-5); all train on the mixed schedule.
VARIANTS = {
    "paper": lambda e: ["--state-spec", "paper"],
    "tuned": lambda e: ["--state-spec", "tuned"],
    # Exploration: hot start cooled to near-greedy (`--agent tuned`: T 1.0 -> 0.05 over 200
    # episodes, the first half of a --quick run); an epsilon floor.
    "tuned+T-anneal": lambda e: ["--state-spec", "tuned", "--agent", "tuned"],
    "tuned+epsilon": lambda e: ["--state-spec", "tuned", "--epsilon", "0.1"],
    # Learning rate: large early, small late.
    "tuned+alpha-decay": lambda e: ["--state-spec", "tuned", "--alpha", "0.3", "--alpha-end",
                                    "0.02", "--anneal-episodes", str(e // 2)],
    # Batch update: duplicates as that many sequential updates instead of one averaged one.
    "tuned+sequential": lambda e: ["--state-spec", "tuned", "--duplicates", "sequential"],
    # Not paper-faithful: a reward for reaching the goal.
    "tuned+goal-bonus": lambda e: ["--state-spec", "tuned", "--goal-bonus", "10"],
    # State features beyond the paper's: the pitch change over the last decision interval,
    # the flipper pose held since the last decision.
    "tuned+pitch-rate": lambda e: ["--state-spec", "tuned-pitch-rate"],
    "tuned+last-action": lambda e: ["--state-spec", "tuned-last-action"],
}
PAPER_REWARD = {name: "goal-bonus" not in name for name in VARIANTS}


def main() -> None:
  p = cli.Parser()
  p.add_argument("--quick", action="store_true")
  p.add_argument("--backend", default="cpu", choices=("mjx", "cpu"))
  p.add_argument("--physics-impl", default="auto", choices=("auto", "warp", "jax"))
  p.add_argument("--num-envs", type=_shared.env_count, default=None)
  p.add_argument("--episodes", type=_shared.positive_int, default=None)
  p.add_argument("--heldout-stairs", type=_shared.positive_int, default=None,
                 help="held-out stairs per direction for the final ranking")
  p.add_argument("--variants", nargs="+", choices=tuple(VARIANTS), default=list(VARIANTS))
  p.add_argument("--out", type=Path, default=Path("experiments/out/learning_study"))
  a = p.parse_args()
  outdir.claim_or_exit(a.out, "experiments/learning_study")  # Before any work; never a user's dir.
  q = a.quick
  envs = a.num_envs or (16 if q else 4096)
  episodes = a.episodes or (400 if q else 20000)
  n_heldout = a.heldout_stairs or (10 if q else 40)
  from mjx_flipper import checkpoint, heldout
  rows = []
  for name in a.variants:
    t0 = time.perf_counter()
    wall_file = a.out / name / "train_wall_s.txt"
    run = _shared.train_run(a.out / name, 0, episodes, envs,
                            ["--backend", a.backend, "--physics-impl", a.physics_impl,
                             "--schedule", "mixed", "--heldout-every", str(max(1, episodes // 4)),
                             "--heldout-stairs", "4", *VARIANTS[name](episodes)])
    if not wall_file.is_file():  # Trained now, not reused from an earlier invocation.
      wall_file.write_text(f"{time.perf_counter() - t0:.1f}\n")
    wall = float(wall_file.read_text())
    suite = a.out / name / "heldout_suite"
    runs = heldout.read_runs(suite / "heldout_runs.csv") \
        if (suite / "heldout_runs.csv").is_file() else []
    if len(runs) != 2 * n_heldout:  # Not this suite's size yet: score the table now.
      runs = heldout.evaluate(checkpoint.load_table(run), n_heldout, seed=0, tries=3)
      heldout.write(runs, suite)
    climbable = [r for r in runs if r["oracle"]]
    share = lambda key, sub: sum(r[key] for r in sub) / max(1, len(sub))
    rows.append(dict(variant=name, paper_reward="yes" if PAPER_REWARD[name] else "no",
                     episodes=episodes, envs=envs, train_wall_s=round(wall, 1),
                     stairs=len(runs), climbable=len(climbable),
                     greedy_on_climbable=round(share("greedy", climbable), 3),
                     best_of_3_on_climbable=round(share("best_of_K", climbable), 3),
                     greedy_all=round(share("greedy", runs), 3),
                     fixed45_all=round(share("fixed45", runs), 3),
                     untrained_all=round(share("untrained", runs), 3),
                     greedy_all_ci95=round(heldout._ci95(sum(r["greedy"] for r in runs),
                                                         len(runs)), 3)))
    print(rows[-1], flush=True)
  rows.sort(key=lambda r: -r["greedy_on_climbable"])
  with (a.out / "study.csv").open("w", newline="") as f:
    w = csv.DictWriter(f, fieldnames=list(rows[0]), lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
  (a.out / "study.md").write_text(
      "Learning study: variants ranked by held-out greedy success on the climbable subset\n\n"
      + _shared.md_table(rows))
  _plot(a.out, [r["variant"] for r in rows])
  print(_shared.md_table(rows))


def _plot(out: Path, names) -> None:
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  import numpy as np
  fig, ax = plt.subplots(figsize=(6, 4))
  for name in names:
    path = out / name / "heldout.csv"
    if not path.exists():
      continue
    d = np.atleast_1d(np.genfromtxt(path, delimiter=",", names=True))
    if d.size:
      ax.plot(d["wall_s"], d["heldout_success"], "o-", label=name)
  ax.set(xlabel="training wall-clock (s)", ylabel="held-out greedy success (small set)",
         ylim=(0, 1), title="Held-out success vs training time")
  ax.legend()
  fig.tight_layout()
  fig.savefig(out / "success_vs_time.png", dpi=110)
  plt.close(fig)


if __name__ == "__main__":
  main()
