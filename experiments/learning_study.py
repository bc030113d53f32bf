"""What learns: train state-spec, exploration, learning-rate, batch-update and reward variants
on a terrain family (default the deployable `mix`), rank them on the held-out suite.

  python experiments/learning_study.py --quick          # minutes on a 2-core CPU
  python experiments/learning_study.py --backend mjx    # on a GPU: 4096 worlds per variant

Each variant trains from the same seed for the same number of episodes (the physics per
episode is the same for every spec; the table update is under 1 % of a tick), logging
held-out greedy success to its heldout.csv; then every table runs the held-out suite
(`mjx_flipper.evaluation.heldout`: every terrain family, both directions, from a stream training never
draws) and the variants are ranked by greedy success over the whole suite, beside fixed 45,
the untrained table, the best single fixed pose and the oracle. The fixed and scripted
policies of the suite run once (`heldout_baselines.csv`) and serve every variant. Writes to
--out: study.md / study.csv (one row per variant), success_vs_time.png (held-out greedy
success against training wall-clock, per variant) and each variant's run and suite. A
variant already trained and scored in --out is reused, so the study can be extended or
rerun after an interruption.
"""

from __future__ import annotations

import csv
import time
from pathlib import Path

import _shared

from mjx_flipper.io import errors, outdir
from mjx_flipper.training import flags  # noqa: E402
from terrains import families  # noqa: E402

# name -> the run's settings (`training_run.new_config`'s keywords: train's flags) for a run
# of `episodes` episodes. All but the goal-bonus variant
# keep the paper's reward (eqs. 3-5); all train on the mixed schedule.
VARIANTS = {
    "paper": lambda e: dict(state_spec="paper"),
    # The tiny layout (front-left horizontal and 30 deg down rays, the paper's bins): the
    # `tuned` spec of the physics v2 study, with its agent and reward variants.
    "tiny": lambda e: dict(state_spec="tiny"),
    # Exploration: hot start cooled to near-greedy (`--agent anneal`: T 1.0 -> 0.05 over 200
    # episodes, the first half of a --quick run); an epsilon floor.
    "tiny+T-anneal": lambda e: dict(state_spec="tiny", preset="anneal"),
    "tiny+epsilon": lambda e: dict(state_spec="tiny", epsilon=0.1),
    # Learning rate: large early, small late.
    "tiny+alpha-decay": lambda e: dict(state_spec="tiny", alpha=0.3, alpha_end=0.02,
                                   anneal_episodes=e // 2),
    # Batch update: duplicates as that many sequential updates instead of one averaged one.
    "tiny+sequential": lambda e: dict(state_spec="tiny", duplicates="sequential"),
    # Not paper-faithful: a reward for reaching the goal.
    "tiny+goal-bonus": lambda e: dict(state_spec="tiny", goal_bonus=10.0),
    # State features beyond the paper's: the pitch change over the last decision interval,
    # the flipper pose held since the last decision.
    "tiny+pitch-rate": lambda e: dict(state_spec="tiny-pitch-rate"),
    "tiny+last-action": lambda e: dict(state_spec="tiny-last-action"),
    # A state that sees a step (`spec.STEP`: down-ray edges at a step top, a face and a drop,
    # finer pitch; the study's winner, `--state-spec tuned`) alone, with the side ray, and
    # with the exploration variants.
    "step": lambda e: dict(state_spec="step"),
    "step-side": lambda e: dict(state_spec="step-side"),
    "step+epsilon": lambda e: dict(state_spec="step", epsilon=0.1),
    "step+T-anneal": lambda e: dict(state_spec="step", preset="anneal"),
    # The two state features above on `step` (the deploy table stalls on the LiDAR stair).
    "step+pitch-rate": lambda e: dict(state_spec="step-pitch-rate"),
    "step+last-action": lambda e: dict(state_spec="step-last-action"),
    # The TD target: expected SARSA's mean over the exploring policy instead of the max.
    "step+expected-SARSA": lambda e: dict(state_spec="step", algorithm="expected-sarsa"),
}
PAPER_REWARD = {name: "goal-bonus" not in name for name in VARIANTS}


def suite_families(terrain: str) -> tuple[str, ...]:
  """The final ranking's default families: the suite's, then the terrain's own that it lacks.

  So a table trained on a mix with `steep` (or a plug-in's family) is also scored there.
  """
  from mjx_flipper.evaluation import heldout
  extra = [f for f in families.members(terrain) if f not in heldout.SUITE_FAMILIES]
  return (*heldout.SUITE_FAMILIES, *extra)


def main() -> None:
  p = flags.Parser()
  p.add_argument("--quick", action="store_true")
  p.add_argument("--backend", default="cpu", choices=("mjx", "cpu"))
  p.add_argument("--physics-impl", default="auto", choices=flags.PHYSICS_IMPLS)
  p.add_argument("--num-envs", type=_shared.env_count, default=None)
  p.add_argument("--episodes", type=_shared.positive_int, default=None)
  p.add_argument("--terrain", default="mix", choices=families.names(),
                 help="the family or mix the variants train on (default mix; plug-ins' too)")
  p.add_argument("--heldout-stairs", type=_shared.positive_int, default=None,
                 help="held-out stairs per (family, direction) cell for the final ranking")
  p.add_argument("--heldout-families", nargs="+", choices=tuple(families.FAMILIES),
                 default=None,
                 help="the suite's families (default: the six suite families and the "
                      "terrain's own)")
  p.add_argument("--variants", nargs="+", choices=tuple(VARIANTS), default=list(VARIANTS))
  p.add_argument("--out", type=flags.out_path, default=Path("experiments/out/learning_study"))
  a = p.parse_args()
  outdir.claim(a.out, "experiments/learning_study")  # Before any work; never a user's dir.
  q = a.quick
  envs = a.num_envs or (16 if q else 4096)
  episodes = a.episodes or (400 if q else 20000)
  n_heldout = a.heldout_stairs or (10 if q else 40)
  from mjx_flipper.evaluation import heldout, heldout_report
  from mjx_flipper.training import policy_files
  suite_rows = heldout.stairs(n_heldout, seed=0,
                              names=a.heldout_families or suite_families(a.terrain))
  base_file = a.out / "heldout_baselines.csv"
  base = heldout_report.read_baselines(suite_rows, base_file)
  if base is None:  # Table-free: once per suite, for every variant.
    base = heldout.baselines(suite_rows)
    heldout_report.write_baselines(suite_rows, base, base_file)
  _earlier_rows(a.out / "study.csv", set(), len(suite_rows), a.terrain)  # Before any work.
  rows = []
  for name in a.variants:
    t0 = time.perf_counter()
    wall_file = a.out / name / "train_wall_s.txt"
    run = _shared.train_run(a.out / name, 0, episodes, envs, max(1, episodes // 4), 1,
                            backend=a.backend, physics_impl=a.physics_impl, schedule="mixed",
                            terrain=a.terrain, **VARIANTS[name](episodes))
    if not wall_file.is_file():  # Trained now, not reused from an earlier invocation.
      wall_file.write_text(f"{time.perf_counter() - t0:.1f}\n")
    wall = _read_number(wall_file)
    suite = a.out / name / "heldout_suite"
    runs = heldout_report.read_runs(suite / "heldout_runs.csv") \
        if (suite / "heldout_runs.csv").is_file() else []
    if [heldout.Row(*(r[k] for k in heldout.ROW_FIELDS)) for r in runs] != suite_rows:
      runs = heldout.evaluate(policy_files.load_table(run), suite_rows, tries=3, base=base)
      heldout_report.write(runs, suite)
    g = heldout_report.summary(runs)["goals"]
    share = lambda key: round(sum(r[key] for r in runs) / len(runs), 3)
    rows.append(dict(variant=name, paper_reward="yes" if PAPER_REWARD[name] else "no",
                     terrain=a.terrain, episodes=episodes, envs=envs,
                     train_wall_s=round(wall, 1), stairs=len(runs),
                     greedy=g["greedy"], greedy_ci95=g["greedy_ci95"],
                     best_of_3=share("best_of_K"), fixed45=share("fixed45"),
                     untrained=share("untrained"),
                     best_single_pose=f"{g['best_single_pose']} {g['best_single_pose_success']}",
                     oracle=g["oracle"], greedy_over_oracle=g["greedy_over_oracle"]))
    print(rows[-1], flush=True)
  # A study extended by a later invocation keeps the variants scored before (on this suite).
  ran = {r["variant"] for r in rows}
  rows += _earlier_rows(a.out / "study.csv", ran, len(suite_rows), a.terrain)
  rows.sort(key=lambda r: -float(r["greedy"]))
  with outdir.atomic(a.out / "study.csv") as tmp, tmp.open("w", newline="") as f:
    w = csv.DictWriter(f, fieldnames=list(rows[0]), lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
  outdir.write_atomic(a.out / "study.md",
      "Learning study: variants ranked by held-out greedy success over the whole suite\n\n"
      + _shared.md_table(rows))
  _plot(a.out, [r["variant"] for r in rows])
  print(_shared.md_table(rows))


def _read_number(path: Path) -> float:
  try:
    return float(path.read_text())
  except (OSError, UnicodeDecodeError, ValueError):
    raise SystemExit(f"error: {path} is not this study's (a number of seconds); move it "
                     "away to train that variant again") from None


def _earlier_rows(path: Path, ran: set, stairs: int, terrain: str) -> list:
  """The rows of an earlier invocation's study.csv to keep: other variants scored on this
  suite and terrain. A file that is not a study.csv is one line, not a traceback."""
  if not path.is_file():
    return []
  try:
    with path.open(newline="", encoding="utf-8") as f:
      earlier = list(csv.DictReader(f))
    for r in earlier:
      if not {"variant", "stairs", "terrain", "greedy"} <= set(r) or None in r.values():
        raise ValueError("its columns are not a study's")
      float(r["greedy"])
  except (OSError, UnicodeDecodeError, ValueError, csv.Error) as e:
    raise SystemExit(f"error: {path} is not this study's ({e}); move it away") from None
  return [r for r in earlier if r["variant"] not in ran and r["stairs"] == str(stairs)
          and r["terrain"] == terrain]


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
  errors.run(main)
