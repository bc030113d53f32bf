"""The spread over seeds of scored tables, by family, beside every baseline.

Reads the held-out reports `experiments/score_tables.py` wrote (`SCORES/<table>/heldout/
heldout.json`) and writes one Markdown table: per family the stairs, fixed 45, the untrained
table, the best single fixed pose, the family's own best pose and the oracle (the same for
every table: the suite's table-free policies), then each group's greedy success as min /
median / max over its tables, and how many of them fall below the best single pose (the
whole suite) or the family's best pose by more than one stair in 20.

  python experiments/seed_spread.py SCORES --group "deploy command=pop1_s" \
      --group "population of 4=pop4_s" --out SCORES/spread.md
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

import _shared  # noqa: F401  (puts the repo on sys.path)

from mjx_flipper.evaluation import heldout, heldout_report
from mjx_flipper.io import errors, outdir
from mjx_flipper.training import flags


def _group(text: str) -> tuple[str, str]:
  label, sep, prefix = text.partition("=")
  if not sep or not label or not prefix:
    raise argparse.ArgumentTypeError(f"expected LABEL=TABLE_PREFIX, got {text!r}")
  return label, prefix


def read(scores: Path, prefix: str, stem: str = "heldout") -> dict[str, dict]:
  """{table: its heldout.json} for the tables in `scores` whose name starts with `prefix`
  (`stem`: "validation" for the validation stream's reports)."""
  found = {}
  for p in sorted(scores.glob(f"{prefix}*/{stem}/heldout.json")):
    try:
      found[p.parents[1].name] = json.loads(p.read_text())
    except (OSError, ValueError) as e:
      raise SystemExit(f"error: cannot read {p}: {e}") from None
  if not found:
    raise SystemExit(f"error: no {prefix}*/{stem}/heldout.json under {scores}")
  return found


def spread(groups: dict[str, dict[str, dict]]) -> str:
  """The Markdown table of `groups` ({label: {table: heldout.json}})."""
  first = next(iter(next(iter(groups.values())).values()))
  fams = [r["family"] for r in first["families"]]
  head = ["family", "stairs", "fixed 45", "untrained",
          f"best single pose ({first['goals']['best_single_pose']})", "family's best pose",
          "oracle"]
  head += [f"greedy, {label}: min / median / max (below the pose)" for label in groups]
  md = ["| " + " | ".join(head) + " |", "|---|" + "---:|" * (len(head) - 1)]
  for fam in fams:
    base = next(r for r in first["families"] if r["family"] == fam)
    c = heldout_report.cell
    row = [fam, str(base["stairs"]), c(base["fixed45"]), c(base["untrained"]),
           c(base["single_pose"]), f"{c(base['family_pose'])} ({base['pose']})",
           c(base["oracle"])]
    for tables in groups.values():
      rates, below = [], 0
      for summ in tables.values():
        g = summ["goals"]
        if fam == "all":  # Against the best single pose, by any stair.
          rates.append(g["greedy"])
          below += round(g["greedy"] * g["stairs"]) < round(
              g["best_single_pose_success"] * g["stairs"])
        else:  # Against the family's own best pose, by more than one stair in 20.
          v = g["per_family"][fam]
          rates.append(v["greedy"] / v["stairs"])
          below += v["family_pose_passes"] - v["greedy"] > v["stairs"] / 20
      row.append(f"{min(rates):.2f} / {statistics.median(rates):.3f} / {max(rates):.2f} "
                 f"({below} of {len(rates)})")
    md.append("| " + " | ".join(row) + " |")
  return "\n".join(md) + "\n"


def main(argv=None) -> int:
  p = flags.Parser(description=__doc__.splitlines()[0])
  p.add_argument("scores", type=Path, help="an experiments/score_tables.py --out dir")
  p.add_argument("--group", type=_group, action="append", required=True,
                 metavar="LABEL=TABLE_PREFIX", help="tables whose names start with the prefix")
  p.add_argument("--stream", choices=("test", "validation"), default="test",
                 help="the reports of score_tables.py --stream (default test)")
  p.add_argument("--out", type=flags.out_path, required=True, help="the Markdown file to write")
  a = p.parse_args(argv)
  if a.out.exists() or a.out.is_symlink():
    raise SystemExit(f"error: --out {a.out} exists; choose a new file")
  outdir.check_appendable(a.out, "--out")
  stem = "validation" if a.stream == "validation" else "heldout"
  text = spread({label: read(a.scores, prefix, stem) for label, prefix in a.group})
  outdir.write_atomic(a.out, text)
  print(text + f"wrote {a.out}")
  return 0


if __name__ == "__main__":
  errors.run(main)
