"""`python -m mjx_flipper.eval`: evaluate a learned policy against flippers held at 45 deg in
C MuJoCo (`evaluation.paper`), on the paper's environments or the held-out suite
(`evaluation.heldout`).

The practical phase of the method: the operator only commands "forward", the flippers follow
the learned policy greedily (`auto`), against both pairs held at 45 deg (`fixed`). Writes the
paper's Table II (success) and Table III (E and V of the pseudo angular velocity), the omega
time series and their plots (Figs. 21-22).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from mjx_flipper.evaluation import paper
from mjx_flipper.io import errors, outdir
from mjx_flipper.training import flags, policy_files
from terrains import catalog
from terrains.catalog import PAPER as PAPER_ENVS
from terrains.families import FAMILIES
from terrains.families import SUITE as SUITE_FAMILIES


def _csv_list(choices):
  def parse(text):
    items = [t.strip() for t in text.split(",") if t.strip()]
    bad = [t for t in items if t not in choices]
    if bad or not items:
      raise argparse.ArgumentTypeError(f"unknown {bad or text!r}; choose from {', '.join(choices)}")
    twice = sorted({t for t in items if items.count(t) > 1})
    if twice:  # It would be scored twice and weigh double in the summary.
      raise argparse.ArgumentTypeError(f"{', '.join(twice)} named twice")
    return tuple(items)
  return parse


def parser():
  from mjx_flipper.training.flags import Parser
  p = Parser(prog="python -m mjx_flipper.eval", description=__doc__.splitlines()[0])
  p.add_argument("--checkpoint", type=Path, default=None,
                 help="training output dir (default: the newest under runs/)")
  p.add_argument("--envs", type=_csv_list(catalog.names() + ("heldout",)), default=None,
                 help=f"comma list of {', '.join(catalog.names())}, heldout (default: the "
                 "paper's three)")
  p.add_argument("--heldout-stairs", type=flags.suite_stairs, default=10,
                 help="heldout: stairs per (family, direction) cell (a stream training never "
                 f"draws; {sum(len(FAMILIES[f].directions) for f in SUITE_FAMILIES)} cells)")
  p.add_argument("--heldout-families", type=_csv_list(tuple(FAMILIES)), default=SUITE_FAMILIES,
                 help=f"heldout: comma list of {', '.join(FAMILIES)} (default: "
                 f"{', '.join(SUITE_FAMILIES)}, the mix's)")
  p.add_argument("--heldout-seed", type=flags.seed, default=0)
  p.add_argument("--tries", type=flags.repeats, default=3,
                 help="heldout: Boltzmann tries per stair for best-of-K and the oracle")
  p.add_argument("--directions", type=_csv_list(("climb", "descend")), default=("climb", "descend"))
  p.add_argument("--policies", type=_csv_list(paper.POLICIES), default=paper.POLICIES,
                 help="fixed: both pairs at 45 deg; auto: the learned table, greedy")
  p.add_argument("--boltzmann", action="store_true", help="sample eq. 2 instead of greedy")
  p.add_argument("--cloud", type=Path, default=None,
                 help="the lidar environment from this point cloud instead of the simulated scan")
  p.add_argument("--seeds", type=flags.repeats, default=1,
                 help="runs per cell; seed k > 0 perturbs the start (+-5 cm, +-2 deg yaw)")
  p.add_argument("--out", type=flags.out_path, default=Path("eval_out"))
  p.add_argument("--overwrite", action="store_true",
                 help="replace the files of an earlier eval in --out (refused otherwise)")
  p.add_argument("--video", action="store_true",
                 help="render each run (side view, a frame per 0.1 s control tick: 10 fps) "
                 "to OUT/videos/*.mp4")
  return p


def _check_out(out: Path, writes: tuple[str, ...] = (), overwrite: bool = False) -> None:
  """Refuses an --out it cannot write, one holding files no eval wrote (a run dir, a user's),
  or one holding files this eval would replace (an earlier result) unless `overwrite`."""
  outdir.check_claimable(out, "eval")
  not_files = [f for f in writes if (out / f).exists() and not (out / f).is_file()]
  if not_files:
    raise paper.EvalError(f"--out {out}: {not_files[0]} is not a regular file; this eval "
                          "writes it")
  taken = [f for f in writes if (out / f).exists()]
  if taken and not overwrite:
    raise paper.EvalError(f"--out {out} already holds {', '.join(taken[:3])}"
                    f"{' ...' if len(taken) > 3 else ''} of an earlier eval; pass --overwrite "
                    "to replace them or choose another --out")
  if out.exists() and not out.is_dir():
    raise paper.EvalError(f"--out {out} exists and is not a directory")
  if not (os.access(out, os.W_OK) if out.exists() else outdir.creatable(out)):
    raise paper.EvalError(f"--out {out}: cannot create or write it")


@errors.one_line
def main(argv=None) -> int:
  args = parser().parse_args(argv)
  try:
    return _eval(args)
  except OSError as e:
    line = flags.write_failure(e, args.out)
    if line is None:
      raise
    again = " with --overwrite" if any((args.out / f).exists()
                                        for f in paper.TABLE_FILES + paper.HELDOUT_FILES) else ""
    print(f"{line}; free space, then run it again{again}", file=sys.stderr)
    return 2


def _eval(args) -> int:
  from mjx_flipper.io import video
  from mjx_flipper.io.video import VideoError
  try:
    envs = args.envs or PAPER_ENVS
    if args.cloud is not None and "lidar" not in envs:
      raise paper.EvalError("--cloud builds the lidar environment; add lidar to --envs")
    writes = (paper.HELDOUT_FILES if "heldout" in envs else ()) + (
        paper.TABLE_FILES if set(envs) - {"heldout"} else ())
    if args.video:
      writes += tuple(f"videos/{paper.video_name(e, d, p, k)}"
                      for e, d in paper.cells(envs, args.directions)
                      for p in args.policies for k in range(args.seeds))
    # Before any run: a bad --out must not cost the results, nor an eval an earlier one's.
    _check_out(args.out, writes, args.overwrite)
    if "lidar" in envs:
      paper.lidar_stair("climb", args.cloud)  # A bad cloud fails before any run.
    if args.video:
      video.ensure_backend()  # Before any run, after the flags' own errors.
    table = None
    if "auto" in args.policies or "heldout" in envs:
      run = args.checkpoint or policy_files.newest_run()
      if args.checkpoint is None:
        print(f"evaluating the newest run, {run} (pass --checkpoint DIR for another)")
      table = policy_files.load_policy(run)
    # Only now: a refused command leaves no empty --out. Locked: two evals into one --out
    # would lose one's results.
    outdir.claim(args.out, "eval")
    if "heldout" in envs:
      from mjx_flipper.evaluation import heldout, heldout_report
      rows = heldout.stairs(args.heldout_stairs, args.heldout_seed, args.heldout_families)
      print(f"held-out suite: {len(rows)} stairs, every fixed pose and the table, C MuJoCo on "
            "all cores (a few minutes on 2)", flush=True)
      runs = heldout.evaluate(table, rows, args.tries)
      with outdir.result_set(args.out) as stage:
        report = heldout_report.write(runs, stage)
      print(report)
      print(f"wrote {args.out}/heldout.md, heldout.json, heldout_runs.csv")
      envs = tuple(e for e in envs if e != "heldout")
      if not envs:
        return 0
    runs = paper.evaluate(envs, args.directions, args.policies, args.seeds, table,
                          args.boltzmann,
                    args.cloud, args.out / "videos" if args.video else None)
  except (errors.InputError, VideoError) as e:
    print(f"error: {e}", file=sys.stderr)
    return 2
  args.out.mkdir(parents=True, exist_ok=True)
  with outdir.result_set(args.out) as out:
    paper.write_results(runs, out)
  print(f"wrote {args.out}/table2.*, table3.*, angular_velocity.csv, runs.json, fig21/fig22 PNGs")
  return 0


if __name__ == "__main__":
  sys.exit(main())
