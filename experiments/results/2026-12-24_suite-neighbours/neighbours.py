"""The held-out suite's stairs that only 1-3 fixed poses pass, each passing pose run again on the
same stair 1 and 2 cm lower and higher (C MuJoCo): is the pass a result or a chance?
  python experiments/results/2026-12-24_suite-neighbours/neighbours.py BASELINES_CSV > out.txt
The rows go to stdout as they are measured, a progress bar with its ETA to stderr."""
import csv
import sys
from pathlib import Path

from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))

from mjx_flipper.evaluation import heldout  # noqa: E402
from mjx_flipper.physics import sim  # noqa: E402

rows = list(csv.DictReader(open(sys.argv[1])))
poses = [k for k in rows[0] if "/" in k and ":" not in k]
print("family,direction,n_steps,rise,tread,seed,passing_poses,pose,neighbours_passed_of_4")
narrow = [(r, [p for p in poses if r[p] == "True"]) for r in rows]
narrow = [(r, ok) for r, ok in narrow if 1 <= len(ok) <= 3]
bar = tqdm(total=sum(len(ok) for _, ok in narrow), desc="narrow passes", unit="pose",
           file=sys.stderr)
for r, ok in narrow:
  for p in ok:
    front, rear = (float(x) for x in p.split("/"))
    passed = sum(heldout.passes(heldout.stair_of(heldout.Row(
        r["family"], r["direction"], int(r["n_steps"]), float(r["rise"]) + d, float(r["tread"]),
        int(r["seed"]))), sim.fixed(front, rear)) for d in (-0.02, -0.01, 0.01, 0.02))
    print(f"{r['family']},{r['direction']},{r['n_steps']},{float(r['rise']):.4f},{r['tread']},"
          f"{r['seed']},{len(ok)},{p},{passed}", flush=True)
    bar.update()
bar.close()
