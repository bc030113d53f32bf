"""Export a trained policy as a small file: `python -m mjx_flipper.export --help`.

A paper-spec checkpoint is a 1 GiB table of which a trained run visits a few dozen rows. The
policy file (`.npz`) holds the state spec, the robot it was trained on and only the visited
rows (kilobytes), or a PPO run's actor network and normalizer (tens of kilobytes): what a
team copies onto a robot. `eval --checkpoint`, `drive --checkpoint`
and the Gymnasium env take it wherever they take a run directory (`policy_files.load_table`).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from mjx_flipper.evaluation import policy
from mjx_flipper.training import checkpoint, flags, policy_files, run_config
from mjx_flipper.io import errors


def export(run: Path, out: Path, member: int | None = None) -> str:
  """Writes the policy of `run` (its deployed table or network, or its population's
  `member`) to `out` (atomically; a second export to the same name gets FileExistsError, not
  a mix); returns what it holds ("31 visited states", "a 2x64 network")."""
  pol = policy_files.load_policy(run, member)
  config = run_config.read_config(checkpoint.run_dir_of(run))
  if pol.kind == "table":  # The visited rows only, of a table of up to 1 GiB.
    pol = policy.Table(policy.SparseTable.of(np.asarray(pol.q)), pol.state_spec)
  policy.save(pol, out, config["env"]["world"]["robot"], str(Path(run).resolve()))
  if pol.kind == "table":
    return f"{len(pol.q.rows)} visited states"
  if pol.kind == "network":
    return f"a {len(pol.layers) - 1}x{pol.layers[0][0].shape[1]} network"
  return f"a {pol.kind} policy"


@errors.one_line
def main(argv=None) -> int:
  p = flags.Parser(prog="python -m mjx_flipper.export", description=__doc__.splitlines()[0])
  p.add_argument("--checkpoint", type=Path, required=True, help="a training output dir")
  p.add_argument("--out", type=flags.out_path, required=True, metavar="POLICY.npz")
  p.add_argument("--member", type=flags.count, default=None, metavar="K",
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
  print(f"{n} -> {a.out} ({a.out.stat().st_size:,} bytes)")
  return 0


if __name__ == "__main__":
  sys.exit(main())
