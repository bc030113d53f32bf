"""Helpers the experiment scripts share: train one run in-process, evaluate a table, stats."""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from mjx_flipper.training.flags import num_envs as env_count  # noqa: E402,F401  Worlds at once.
from mjx_flipper.training.flags import positive_int  # noqa: E402,F401  The scripts' count type.

# config.json fields that do not change what a run trains: its id and how it is logged.
_NOT_THE_RUN = ("run_id", "threads", "heldout_every", "heldout_stairs", "heldout_share")


def _first_difference(a, b, at: str = ""):
  """(dotted field, a's value, b's value) of the first field where two JSON objects differ,
  or None."""
  if isinstance(a, dict) and isinstance(b, dict):
    for k in sorted(set(a) | set(b)):
      d = _first_difference(a.get(k), b.get(k), f"{at}.{k}" if at else k)
      if d:
        return d
    return None
  return None if a == b else (at, a, b)


def train_run(out: Path, seed: int, episodes: int, num_envs: int, heldout_every: int = 200,
              heldout_stairs: int = 8, **config) -> Path:
  """Trains into `out` (`training_run.start`; `config`: `training_run.new_config`'s keywords,
  train's flags), or reuses the finished run there, or resumes an interrupted one (never
  deletes it: a dir that is not one of its runs is refused)."""
  from mjx_flipper.training import checkpoint, run_config, training_run
  options = training_run.Options(episodes=episodes, heldout_every=heldout_every,
                                 heldout_stairs=heldout_stairs, progress=False)
  wanted = training_run.new_config(num_envs=num_envs, seed=seed, options=options, **config)
  if (out / "config.json").is_file():
    try:
      saved = run_config.read_config(out)
    except checkpoint.CheckpointError as e:
      raise SystemExit(f"error: {e}") from None
    differs = _first_difference(
        {k: v for k, v in saved.items() if k not in _NOT_THE_RUN},
        {k: v for k, v in json.loads(json.dumps(wanted)).items() if k not in _NOT_THE_RUN})
    if differs:  # Reused only as the run asked for, never another one under its name.
      k, was, asked = differs
      raise SystemExit(f"error: {out} holds a run with {k} {was!r}, this study asks for "
                       f"{asked!r}; choose another --out")
  if (out / "learning_curve.png").is_file():  # Written last: the run finished.
    return out  # Reuse it: experiments can be rerun after an interruption.
  if (out / "config.json").is_file():  # Interrupted: continue from its last checkpoint.
    summary = training_run.resume(out, options)
  else:
    summary = training_run.start(out, wanted, options)
  if summary.interrupted:
    raise SystemExit(f"training {out} interrupted; run the experiment again to continue it")
  print(summary.line())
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
  """`heldout_report.md_table`, ending in a newline."""
  from mjx_flipper.evaluation import heldout_report
  return heldout_report.md_table(rows) + "\n"

