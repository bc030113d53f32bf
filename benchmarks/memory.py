"""Peak device memory vs num-envs and Q-table size (one subprocess per point: peaks are
cumulative within a process).

  python benchmarks/memory.py --num-envs 4096 16384 --specs tiny paper
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import common

from mjx_flipper.core import spec
from mjx_flipper.io import errors, outdir
from mjx_flipper.training import flags  # noqa: E402

# XLA CPU keeps no device memory statistics: there the process's peak RSS stands in (it also
# holds Python, MuJoCo and the compiler, so it is an upper bound of the arrays' share).
PROBE = """
import json, resource, sys
sys.path.insert(0, {bench!r})
import throughput, jax
from mjx_flipper.core import spec
r = throughput.full_tick("mjx", {n}, 2, {spec!r})
stats = jax.devices()[0].memory_stats() or {{}}
if "peak_bytes_in_use" in stats:
  peak, what = stats["peak_bytes_in_use"], "device peak in use"
else:
  peak, what = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024, "host peak RSS"
print("RESULT", json.dumps(dict(num_envs={n}, state_spec={spec!r},
      table_mib=round(spec.PRESETS[{spec!r}].table_bytes() / 2**20, 1),
      peak_mib=round(peak / 2**20), measured=what)))
"""


def main() -> None:
  p = flags.Parser()
  p.add_argument("--num-envs", type=common.num_envs, nargs="+", default=[4096, 16384])
  p.add_argument("--specs", nargs="+", default=["tiny", "paper"], choices=tuple(spec.PRESETS))
  p.add_argument("--out", type=flags.out_path, default=Path("benchmarks/out"))
  p.add_argument("--results", type=Path, default=None)
  a = p.parse_args()
  outdir.check_appendable(a.results)  # Before the claim: a refusal leaves no dir.
  outdir.claim(a.out, "benchmarks")  # Before any work; never a user's dir.
  rows = []
  for st in a.specs:
    for n in a.num_envs:
      code = PROBE.format(bench=str(Path(__file__).parent), n=n, spec=st)
      res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
      line = [ln for ln in res.stdout.splitlines() if ln.startswith("RESULT")]
      row = json.loads(line[0][7:]) if line else dict(num_envs=n, state_spec=st, table_mib="",
                                                       peak_mib="failed (out of memory?)",
                                                       measured="")
      print(row, flush=True)
      rows.append(row)
  common.write_csv(a.out / "memory.csv", rows)
  common.plot(a.out / "memory.png", [r for r in rows if isinstance(r["peak_mib"], int)],
              "num_envs", ["peak_mib"], "peak device memory", "MiB")
  if a.results:
    common.append_results(a.results, "peak device memory", rows)


if __name__ == "__main__":
  errors.run(main)
