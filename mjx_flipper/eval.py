"""Evaluate flipper policies on C MuJoCo: the library and its CLI, `python -m mjx_flipper.eval`
(import it as `from mjx_flipper import eval as eval_lib`: the builtin `eval` keeps its name).

The practical phase of the method: the operator only commands "forward", the flippers follow
the learned table greedily (`auto`), against both pairs held at 45 deg (`fixed`). Writes the
paper's Table II (success) and Table III (E and V of the pseudo angular velocity), the omega
time series and their plots (Figs. 21-22).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import os
import sys
from pathlib import Path

import numpy as np

from mjx_flipper import cli, metrics, outdir
from terrains import catalog
from terrains.catalog import directions as directions_of
from terrains.families import FAMILIES
from terrains.families import SUITE as SUITE_FAMILIES
from terrains.catalog import PAPER as PAPER_ENVS

POLICIES = ("fixed", "auto")


class EvalError(ValueError):
  """Bad input: one line for the user, exit 2."""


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
  from mjx_flipper.cli import Parser, positive_int
  p = Parser(prog="python -m mjx_flipper.eval", description=__doc__.splitlines()[0])
  p.add_argument("--checkpoint", type=Path, default=None,
                 help="training output dir (default: the newest under runs/)")
  p.add_argument("--envs", type=_csv_list(catalog.names() + ("heldout",)), default=None,
                 help=f"comma list of {', '.join(catalog.names())}, heldout (default: the "
                 "paper's three)")
  p.add_argument("--heldout-stairs", type=cli.suite_stairs, default=10,
                 help="heldout: stairs per (family, direction) cell (a stream training never "
                 f"draws; {sum(len(FAMILIES[f].directions) for f in SUITE_FAMILIES)} cells)")
  p.add_argument("--heldout-families", type=_csv_list(tuple(FAMILIES)), default=SUITE_FAMILIES,
                 help=f"heldout: comma list of {', '.join(FAMILIES)} (default: "
                 f"{', '.join(SUITE_FAMILIES)}, the mix's)")
  p.add_argument("--heldout-seed", type=cli.seed, default=0)
  p.add_argument("--tries", type=cli.repeats, default=3,
                 help="heldout: Boltzmann tries per stair for best-of-K and the oracle")
  p.add_argument("--directions", type=_csv_list(("climb", "descend")), default=("climb", "descend"))
  p.add_argument("--policies", type=_csv_list(POLICIES), default=POLICIES,
                 help="fixed: both pairs at 45 deg; auto: the learned table, greedy")
  p.add_argument("--boltzmann", action="store_true", help="sample eq. 2 instead of greedy")
  p.add_argument("--cloud", type=Path, default=None,
                 help="the lidar environment from this point cloud instead of the simulated scan")
  p.add_argument("--seeds", type=cli.repeats, default=1,
                 help="runs per cell; seed k > 0 perturbs the start (+-5 cm, +-2 deg yaw)")
  p.add_argument("--out", type=cli.out_path, default=Path("eval_out"))
  p.add_argument("--overwrite", action="store_true",
                 help="replace the files of an earlier eval in --out (refused otherwise)")
  p.add_argument("--video", action="store_true",
                 help="render each run (side view, a frame per 0.1 s control tick: 10 fps) "
                 "to OUT/videos/*.mp4")
  return p


TABLE_FILES = tuple(f"{t}.{x}" for t in ("table2", "table3") for x in ("md", "csv", "json")) + (
    "angular_velocity.csv", "runs.json", "fig21_angular_velocity.png", "fig22_distribution.png")
HELDOUT_FILES = ("heldout_runs.csv", "heldout.json", "heldout.md")


def video_name(env: str, direction: str, policy_name: str, seed: int) -> str:
  return f"{env}_{direction}_{policy_name}_seed{seed}.mp4"


def _check_out(out: Path, writes: tuple[str, ...] = (), overwrite: bool = False) -> None:
  """Refuses an --out it cannot write, or one holding files this eval would replace (an
  earlier result), unless `overwrite`; creates it otherwise."""
  not_files = [f for f in writes if (out / f).exists() and not (out / f).is_file()]
  if not_files:
    raise EvalError(f"--out {out}: {not_files[0]} is not a regular file; this eval writes it")
  taken = [f for f in writes if (out / f).exists()]
  if taken and not overwrite:
    raise EvalError(f"--out {out} already holds {', '.join(taken[:3])}"
                    f"{' ...' if len(taken) > 3 else ''} of an earlier eval; pass --overwrite "
                    "to replace them or choose another --out")
  if out.exists() and not out.is_dir():
    raise EvalError(f"--out {out} exists and is not a directory")
  if not (os.access(out, os.W_OK) if out.exists() else outdir.creatable(out)):
    raise EvalError(f"--out {out}: cannot create or write it")


def _make_out(out: Path) -> int:
  """Creates --out once every input passed, and locks it (returns the lock's descriptor)."""
  try:
    out.mkdir(parents=True, exist_ok=True)
  except OSError as e:
    raise EvalError(f"--out {out}: cannot create it ({e.strerror})") from None
  try:  # Two evals into one --out would lose one's results.
    return outdir.lock(out, "eval")
  except SystemExit as e:
    raise EvalError(str(e.code).removeprefix("error: ")) from None


def newest_run(root: Path = Path("runs")) -> Path:
  from mjx_flipper import checkpoint
  try:
    return checkpoint.newest_run(root)
  except checkpoint.CheckpointError as e:
    raise EvalError(str(e)) from None


def load_table(path: Path):
  """`checkpoint.load_table`, its errors as `EvalError`."""
  from mjx_flipper import checkpoint
  try:
    return checkpoint.load_table(path)
  except checkpoint.CheckpointError as e:
    raise EvalError(str(e)) from None


def load_policy(path: Path):
  """`policy.load` (a table or a network), its errors as `EvalError`."""
  from mjx_flipper import checkpoint, policy
  try:
    return policy.load(path)
  except checkpoint.CheckpointError as e:
    raise EvalError(str(e)) from None


def lidar_stair(direction: str, cloud: Path | None = None):
  """The LiDAR stair (`terrains.catalog.lidar_stair`), a bad cloud as `EvalError`."""
  from terrains import catalog, cloud_io
  try:
    return catalog.lidar_stair(direction, cloud)
  except cloud_io.CloudError as e:
    raise EvalError(str(e)) from None


def stair_for(env: str, direction: str, seed: int, cloud: Path | None = None):
  from terrains import catalog
  if env == "lidar":
    return lidar_stair(direction, cloud)
  return catalog.stair(env, direction, seed)


def run_cell(env, direction, policy_name, seed, table=None, boltzmann=False,
             cloud: Path | None = None, video_dir: Path | None = None, stair=None) -> dict:
  """One run: success, tipped, time, decisions, E and V, and the omega series.

  `table`: the learned `policy.Policy` (or a (Q-table, state spec) pair) that "auto" runs.
  `stair` (a `terrains.stairs.Stair`) replaces the named environment's stair when given.
  """
  from mjx_flipper import policy, rollout, sim, task
  cfg = task.EnvConfig()
  rng = np.random.default_rng(seed)
  dx, yaw = (rng.uniform(-0.05, 0.05), rng.uniform(-2.0, 2.0)) if seed else (0.0, 0.0)
  stair = stair if stair is not None else stair_for(env, direction, seed, cloud)
  cs = sim.CpuSim(stair, x_offset=dx, yaw=np.deg2rad(yaw))
  if policy_name == "fixed":
    ctl = sim.fixed(speed=cfg.speed)  # The paper's 45 deg baseline.
  else:
    learned = policy.Table(*table) if isinstance(table, tuple) else table
    ctl = policy.Controller(learned, cfg, greedy=not boltzmann, seed=seed)
  recorder = None
  if video_dir is not None:
    from mjx_flipper import video
    recorder = video.Recorder(cs.model, Path(video_dir) / video_name(env, direction, policy_name,
                                                                      seed),
                              fps=round(1 / cfg.control_dt))
  with recorder or contextlib.nullcontext():
    ep = rollout.episode(cs, ctl, cfg, observer=recorder.add if recorder else None)
  return dict(env=env, direction=direction, policy=policy_name, seed=seed, success=ep.success,
              tipped=ep.tipped, time=ep.time, decisions=len(getattr(ctl, "decisions", [])),
              E=ep.E, V=ep.V, t=ep.t.tolist(), omega=ep.omega.tolist())


def _fmt(v, failed):
  s = "nan" if np.isnan(v) else f"{v:.2f}"
  return f"({s})" if failed else s


def tables(runs: list[dict]):
  """Table II rows (success counts) and Table III rows (E, V; failed in parentheses)."""
  order = catalog.names()
  cells = sorted({(r["env"], r["direction"]) for r in runs},
                 key=lambda c: (order.index(c[0]), c[1]))
  policies = [p for p in POLICIES if any(r["policy"] == p for r in runs)]
  t2, t3 = [], []
  for env, d in cells:
    row2, row3 = {"environment": env, "direction": d}, {"environment": env, "direction": d}
    for p in policies:
      rs = [r for r in runs if (r["env"], r["direction"], r["policy"]) == (env, d, p)]
      ok = sum(r["success"] for r in rs)
      row2[p] = ("success" if ok == len(rs) else "failed") if len(rs) == 1 else f"{ok}/{len(rs)}"
      failed = ok < len(rs)
      row3[f"E {p}"] = _fmt(float(np.nanmean([r["E"] for r in rs])), failed)
      row3[f"V {p}"] = _fmt(float(np.nanmean([r["V"] for r in rs])), failed)
    t2.append(row2)
    t3.append(row3)
  return t2, t3


def _write_table(rows, out: Path, stem: str, title: str) -> str:
  from mjx_flipper import heldout
  cols = list(rows[0])
  text = f"**{title}**\n\n" + heldout.md_table(rows) + "\n"
  outdir.write_atomic(out / f"{stem}.md", text)
  with outdir.atomic(out / f"{stem}.csv") as tmp, tmp.open("w", newline="") as f:
    w = csv.DictWriter(f, fieldnames=cols)
    w.writeheader()
    w.writerows(rows)
  outdir.write_atomic(out / f"{stem}.json", json.dumps(rows, indent=2))
  return text


def plot(runs, out: Path) -> None:
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  cells = sorted({(r["env"], r["direction"]) for r in runs})
  fig, axes = plt.subplots(len(cells), 1, figsize=(8, 2.4 * len(cells)), squeeze=False)
  for ax, (env, d) in zip(axes[:, 0], cells):
    for r in runs:
      if (r["env"], r["direction"], r["seed"]) == (env, d, 0):
        ax.plot(r["t"], r["omega"], label=r["policy"] + ("" if r["success"] else " (failed)"))
    ax.set(title=f"{env}, {d}", xlabel="time (s)", ylabel="omega (deg/s)")
    ax.legend(loc="upper right")
  fig.tight_layout()
  with outdir.atomic(out / "fig21_angular_velocity.png") as tmp:
    fig.savefig(tmp, dpi=110)
  plt.close(fig)
  fig, ax = plt.subplots(figsize=(max(6, 1.6 * len(cells) * 2), 3.5))
  data, labels = [], []
  for env, d in cells:
    for p in POLICIES:
      w = np.concatenate([metrics.filtered(r["omega"]) for r in runs
                          if (r["env"], r["direction"], r["policy"]) == (env, d, p)] or [[]])
      if w.size:
        data.append(w)
        labels.append(f"{env}\n{d}\n{p}")
  if data:
    ax.boxplot(data, showfliers=False)
    ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=7)
  ax.set(ylabel="omega (deg/s)", title="Pseudo angular velocity (omega > 0.1 deg/s)")
  fig.tight_layout()
  with outdir.atomic(out / "fig22_distribution.png") as tmp:
    fig.savefig(tmp, dpi=110)
  plt.close(fig)


def evaluate(envs, directions, policies, seeds, table=None, boltzmann=False,
             cloud=None, video_dir=None) -> list[dict]:
  return [run_cell(e, d, p, s, table, boltzmann, cloud, video_dir)
          for e, d in cells(envs, directions)
          for p in policies for s in range(seeds)]


def cells(envs, directions) -> list[tuple[str, str]]:
  """(env, direction) pairs to run: a family that goes one way only is run that way."""
  return [(e, d) for e in envs for d in directions if d in directions_of(e)]


def main(argv=None) -> int:
  args = parser().parse_args(argv)
  args.lock = None
  try:
    return _eval(args)
  except OSError as e:
    line = cli.write_failure(e, args.out)
    if line is None:
      raise
    again = " with --overwrite" if any((args.out / f).exists()
                                        for f in TABLE_FILES + HELDOUT_FILES) else ""
    print(f"{line}; free space, then run it again{again}", file=sys.stderr)
    return 2
  finally:
    if args.lock is not None:  # The lock is the process's; a caller in-process may eval again.
      os.close(args.lock)


def _eval(args) -> int:
  from mjx_flipper import video
  from mjx_flipper.video import VideoError
  try:
    envs = args.envs or PAPER_ENVS
    if args.cloud is not None and "lidar" not in envs:
      raise EvalError("--cloud builds the lidar environment; add lidar to --envs")
    writes = (HELDOUT_FILES if "heldout" in envs else ()) + (
        TABLE_FILES if set(envs) - {"heldout"} else ())
    if args.video:
      writes += tuple(f"videos/{video_name(e, d, p, k)}" for e, d in cells(envs, args.directions)
                      for p in args.policies for k in range(args.seeds))
    # Before any run: a bad --out must not cost the results, nor an eval an earlier one's.
    _check_out(args.out, writes, args.overwrite)
    if "lidar" in envs:
      lidar_stair("climb", args.cloud)  # A bad cloud fails before any run.
    if args.video:
      video.ensure_backend()  # Before any run, after the flags' own errors.
    table = None
    if "auto" in args.policies or "heldout" in envs:
      run = args.checkpoint or newest_run()
      if args.checkpoint is None:
        print(f"evaluating the newest run, {run} (pass --checkpoint DIR for another)")
      table = load_policy(run)
    args.lock = _make_out(args.out)  # Only now: a refused command leaves no empty --out.
    if "heldout" in envs:
      from mjx_flipper import heldout
      rows = heldout.stairs(args.heldout_stairs, args.heldout_seed, args.heldout_families)
      print(f"held-out suite: {len(rows)} stairs, every fixed pose and the table, C MuJoCo on "
            "all cores (a few minutes on 2)", flush=True)
      runs = heldout.evaluate(table, rows, args.tries)
      with outdir.result_set(args.out) as stage:
        report = heldout.write(runs, stage)
      print(report)
      print(f"wrote {args.out}/heldout.md, heldout.json, heldout_runs.csv")
      envs = tuple(e for e in envs if e != "heldout")
      if not envs:
        return 0
    runs = evaluate(envs, args.directions, args.policies, args.seeds, table, args.boltzmann,
                    args.cloud, args.out / "videos" if args.video else None)
  except (EvalError, VideoError) as e:
    print(f"error: {e}", file=sys.stderr)
    return 2
  args.out.mkdir(parents=True, exist_ok=True)
  with outdir.result_set(args.out) as out:
    _write_results(runs, out)
  print(f"wrote {args.out}/table2.*, table3.*, angular_velocity.csv, runs.json, fig21/fig22 PNGs")
  return 0


def _write_results(runs: list[dict], out: Path) -> None:
  """Tables II and III, the angular velocity traces, the runs and Figs. 21-22 into `out`."""
  t2, t3 = tables(runs)
  print(_write_table(t2, out, "table2", "Table II: success per environment and policy"))
  print(_write_table(t3, out, "table3", "Table III: E and V of the pseudo angular velocity "
                     "(deg/s, (deg/s)^2); failed runs in parentheses"))
  with outdir.atomic(out / "angular_velocity.csv") as tmp, tmp.open("w", newline="") as f:
    w = csv.writer(f)
    w.writerow(["env", "direction", "policy", "seed", "t", "omega"])
    for r in runs:
      w.writerows((r["env"], r["direction"], r["policy"], r["seed"], f"{t:.2f}", f"{o:.4f}")
                  for t, o in zip(r["t"], r["omega"]))
  summary = [{k: v for k, v in r.items() if k not in ("t", "omega")} for r in runs]
  outdir.write_atomic(out / "runs.json", json.dumps(summary, indent=2))
  plot(runs, out)


if __name__ == "__main__":
  sys.exit(main())
