"""The held-out suite's results: its statistics (`summary`: by family, direction and rise, the
best single fixed pose and each family's, the oracle, the ride), the places a fixed pose beats
the table (`shortfalls`), and its files (heldout_runs.csv, heldout.json, heldout.md;
`heldout_baselines.csv` for the next table scored on the same stairs). `heldout` runs it."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from mjx_flipper.evaluation.heldout import POSES, RISE_BINS, ROW_FIELDS, Row
from mjx_flipper.io import errors, outdir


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
  out.mkdir(parents=True, exist_ok=True)
  _write_csv(runs, out / "heldout_runs.csv")
  summ = summary(runs)
  outdir.write_atomic(out / "heldout.json", json.dumps(summ, indent=2))
  text = report(summ)
  outdir.write_atomic(out / "heldout.md", text)
  return text

