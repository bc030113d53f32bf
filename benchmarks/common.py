"""Shared output for the benchmark scripts: CSV rows, a log-x PNG, RESULTS.md lines."""

from __future__ import annotations

import csv
import datetime
import platform
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mjx_flipper.training.flags import num_envs, positive_int, seed  # noqa: E402,F401  The scripts' count types.


def versions() -> dict:
  import jax
  import mujoco
  dev = jax.devices()[0]
  try:
    from importlib.metadata import version
    warp = version("warp-lang")
  except Exception:  # noqa: BLE001  Not installed: no Warp impl here.
    warp = "none"
  return {"device": getattr(dev, "device_kind", str(dev)), "jax": jax.__version__,
          "mujoco": mujoco.__version__, "warp": warp, "host_cpus": __import__("os").cpu_count(),
          "python": platform.python_version()}


def write_csv(path: Path, rows: list[dict]) -> None:
  path.parent.mkdir(parents=True, exist_ok=True)
  new = not path.exists()
  with path.open("a", newline="") as f:
    w = csv.DictWriter(f, fieldnames=list(rows[0]), lineterminator="\n")
    if new:
      w.writeheader()
    w.writerows(rows)


def plot(path: Path, rows: list[dict], x: str, ys: list[str], title: str, ylabel: str) -> None:
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  fig, ax = plt.subplots(figsize=(6, 4))
  for y in ys:
    pts = sorted((r[x], r[y]) for r in rows if r.get(y) not in (None, ""))
    if pts:
      ax.plot(*zip(*pts), "o-", label=y)
  ax.set(xscale="log", xlabel=x, ylabel=ylabel, title=title)
  ax.legend()
  fig.tight_layout()
  fig.savefig(path, dpi=110)
  plt.close(fig)


def append_results(path: Path, title: str, rows: list[dict], device: str | None = None) -> None:
  """Appends a dated Markdown table (device and versions in the heading). `device`: the one
  measured where it is not JAX's (a script that steps MuJoCo Warp directly)."""
  v = versions()
  v["device"] = device or v["device"]
  cols = list(rows[0])
  lines = [f"\n## {datetime.date.today()} — {title}: {v['device']}, jax {v['jax']}, "
           f"mujoco {v['mujoco']}, warp-lang {v['warp']}, {v['host_cpus']} host CPUs\n",
           "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
  lines += ["| " + " | ".join(f"{r[c]:,}" if isinstance(r[c], int) else str(r[c])
                              for c in cols) + " |" for r in rows]
  append_results_text(path, "\n".join(lines) + "\n")


def append_results_text(path: Path, text: str) -> None:
  """`text` appended to `path` whole or not at all (`outdir.append_whole`); a write the machine
  refuses exits 2 with one line (the measurement is already in the script's --out CSV)."""
  from mjx_flipper.io import outdir
  from mjx_flipper.training import flags
  try:
    outdir.append_whole(path, text)
  except OSError as e:
    line = flags.write_failure(e, path)
    if line is None:
      raise
    print(f"{line}; {path} is as it was: free space, then run it again", file=sys.stderr)
    raise SystemExit(2) from None


def positive_float(text: str) -> float:
  """argparse type: a duration in seconds."""
  import argparse
  import math
  try:
    v = float(text)
  except ValueError:
    raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
  if not math.isfinite(v) or v <= 0:
    raise argparse.ArgumentTypeError(f"must be more than 0, got {text}")
  return v
