"""Helpers the experiment scripts share: train one run in-process, evaluate a table, stats."""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from mjx_flipper.cli import positive_int  # noqa: E402,F401  The scripts' count type.
from mjx_flipper.cli import num_envs as env_count  # noqa: E402,F401  Worlds at once.


def train_run(out: Path, seed: int, episodes: int, num_envs: int, extra=()) -> Path:
  """Trains into `out`, or reuses the finished run there, or resumes an interrupted one
  (never deletes it: train refuses a dir that is not one of its runs)."""
  from mjx_flipper import train
  if (out / "learning_curve.png").is_file():  # Written last: the run finished.
    return out  # Reuse it: experiments can be rerun after an interruption.
  if (out / "config.json").is_file():  # Interrupted: continue from its last checkpoint.
    args = ["--resume", str(out), "--episodes", str(episodes), "--no-progress"]
  else:
    args = ["--num-envs", str(num_envs), "--episodes", str(episodes), "--seed", str(seed),
            "--out", str(out), "--no-progress", *extra]
  rc = train.main(args)
  if rc != 0:
    raise SystemExit(f"training {out} failed ({rc})")
  return out


def mean_ci95(values) -> tuple[float, float]:
  """Mean and the half-width of its 95 % t-interval (0 for one value, nan-safe)."""
  v = np.asarray([x for x in values if np.isfinite(x)], float)
  if v.size == 0:
    return float("nan"), float("nan")
  if v.size == 1:
    return float(v[0]), 0.0
  from scipy import stats
  return float(v.mean()), float(stats.t.ppf(0.975, v.size - 1) * v.std(ddof=1) / np.sqrt(v.size))


def md_table(rows: list[dict]) -> str:
  """`heldout.md_table`, ending in a newline."""
  from mjx_flipper import heldout
  return heldout.md_table(rows) + "\n"

