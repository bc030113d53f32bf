"""The paper's evaluation in C MuJoCo: one run of a cell (environment, direction, policy,
seed) with its verdict, E and V (`run_cell`), Table II (success) and Table III (E and V of the
pseudo angular velocity), the omega time series and their plots (Figs. 21-22). The command
that runs it is `python -m mjx_flipper.eval`.
"""

from __future__ import annotations

import contextlib
import csv
import json
from pathlib import Path

import numpy as np

from mjx_flipper.evaluation import metrics
from mjx_flipper.io import errors, outdir
from terrains import catalog
from terrains.catalog import directions as directions_of

POLICIES = ("fixed", "auto")


class EvalError(errors.InputError):
  """Bad input: one line for the user, exit 2."""


TABLE_FILES = tuple(f"{t}.{x}" for t in ("table2", "table3") for x in ("md", "csv", "json")) + (
    "angular_velocity.csv", "runs.json", "fig21_angular_velocity.png", "fig22_distribution.png")
HELDOUT_FILES = ("heldout_runs.csv", "heldout.json", "heldout.md")


def video_name(env: str, direction: str, policy_name: str, seed: int) -> str:
  return f"{env}_{direction}_{policy_name}_seed{seed}.mp4"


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
  from mjx_flipper.core import task
  from mjx_flipper.evaluation import policy, rollout
  from mjx_flipper.physics import sim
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
    from mjx_flipper.io import video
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
  from mjx_flipper.evaluation import heldout, heldout_report
  cols = list(rows[0])
  text = f"**{title}**\n\n" + heldout_report.md_table(rows) + "\n"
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


def write_results(runs: list[dict], out: Path) -> None:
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

