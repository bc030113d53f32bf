"""Export a trained table as a small policy file: `python -m mjx_flipper.export --help`.

A paper-spec checkpoint is a 1 GiB table of which a trained run visits a few dozen rows. The
policy file (`.npz`) holds the state spec, the robot it was trained on and only the visited
rows (kilobytes): what a team copies onto a robot. `eval --checkpoint`, `drive --checkpoint`
and the Gymnasium env take it wherever they take a run directory (`checkpoint.load_table`).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from mjx_flipper import checkpoint, cli, outdir


def export(run: Path, out: Path, member: int | None = None) -> int:
  """Writes the policy of `run` (its deployed table, or its population's `member`) to `out`
  (atomically); returns the number of rows kept."""
  q, st = checkpoint.load_table(run, member)
  run_dir = checkpoint.run_dir_of(run)
  config = checkpoint.read_config(run_dir)
  states, rows = checkpoint.visited_rows(np.asarray(q))
  # A new file only: a second export to the same name gets FileExistsError, not a mix.
  with outdir.atomic(out, exclusive=True) as tmp, open(tmp, "wb") as f:
    np.savez_compressed(f, states=states, rows=rows.astype(np.float32),
                        spec=json.dumps(st.to_dict()),
                        robot=json.dumps(config["env"]["world"]["robot"]),
                        source=str(Path(run).resolve()))
  return len(states)


def main(argv=None) -> int:
  p = cli.Parser(prog="python -m mjx_flipper.export", description=__doc__.splitlines()[0])
  p.add_argument("--checkpoint", type=Path, required=True, help="a training output dir")
  p.add_argument("--out", type=cli.out_path, required=True, metavar="POLICY.npz")
  p.add_argument("--member", type=cli.count, default=None, metavar="K",
                 help="a population's member K (default: the member the run deployed)")
  a = p.parse_args(argv)
  if a.out.suffix.lower() != ".npz":
    p.error(f"--out {a.out}: the policy is written as .npz; name it *.npz")
  if a.out.exists() or a.out.is_symlink():  # A dangling link too: it names someone's path.
    print(f"error: --out {a.out} exists; choose a new file", file=sys.stderr)
    return 2
  try:
    n = export(a.checkpoint, a.out, a.member)
  except checkpoint.CheckpointError as e:
    print(f"error: {e}", file=sys.stderr)
    return 2
  except FileExistsError:
    print(f"error: --out {a.out} appeared while exporting (another writer); choose a new "
          "file", file=sys.stderr)
    return 2
  except OSError as e:
    print(f"error: cannot write {a.out}: {e.strerror}", file=sys.stderr)
    return 2
  print(f"{n} visited states -> {a.out} ({a.out.stat().st_size:,} bytes)")
  return 0


if __name__ == "__main__":
  sys.exit(main())
