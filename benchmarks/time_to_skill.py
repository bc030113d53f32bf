"""Wall-clock until the learned table is good on held-out stairs, and to the paper's 1000 episodes.

  python benchmarks/time_to_skill.py --backend mjx --num-envs 4096 --budget-s 240

Trains (mixed climb/descend, random stairs); every --eval-every s it freezes the table and
runs it greedily, in the same batched backend with learning off, on the held-out suite's
stairs (`mjx_flipper.evaluation.heldout`: a stream training never draws), one episode each. Reports
success overall and on the climbable subset (the stairs a fixed pose or the scripted
controller passes in C MuJoCo, computed once before training), and the first time each
reaches 90 % and 95 %, with and without compile time. Evaluation time is not training time.
"""

from __future__ import annotations

import time
from pathlib import Path

import common
import jax

from mjx_flipper.core import spec, task
from mjx_flipper.evaluation import heldout
from mjx_flipper.io import errors, outdir  # noqa: E402
from mjx_flipper.training import backends, flags, heldout_probe


def steady_s_per_1000(rows: list[dict]) -> float | str:
  """Seconds per 1000 episodes between the first and the last evaluation row."""
  if len(rows) < 2 or rows[-1]["episodes"] == rows[0]["episodes"]:
    return "-"
  dt = rows[-1]["train_s"] - rows[0]["train_s"]
  return round(1000 * dt / (rows[-1]["episodes"] - rows[0]["episodes"]), 1)


def _climbable(rows, cache: Path):
  """`heldout.climbable(rows)`, kept in `cache` for the next variant on the same suite (it
  depends on the stairs and the robot only: fixed poses and the scripted controller)."""
  import numpy as np
  if cache.exists():  # Never overwritten: a file of another suite (or not ours) is an error.
    try:
      saved = np.load(cache)
    except (OSError, ValueError) as e:
      raise SystemExit(f"error: --climbable-cache {cache} is not a climbable cache: {e}")
    if saved.shape != (len(rows),):
      raise SystemExit(f"error: --climbable-cache {cache} holds {saved.size} stairs, this "
                       f"suite {len(rows)}; give another file")
    return saved
  ok = heldout.climbable(rows)
  cache.parent.mkdir(parents=True, exist_ok=True)
  np.save(cache, ok)
  return ok


def main() -> None:
  p = flags.Parser()
  p.add_argument("--backend", choices=("mjx", "cpu"), default="mjx")
  p.add_argument("--num-envs", type=common.num_envs, default=4096)
  p.add_argument("--heldout-stairs", type=common.positive_int, default=64,
                 help="held-out stairs per direction")
  p.add_argument("--eval-every", type=common.positive_float, default=30.0, help="s of training between evals")
  p.add_argument("--budget-s", type=common.positive_float, default=240.0, help="training wall-clock budget")
  p.add_argument("--state-spec", default="paper", choices=tuple(spec.PRESETS))
  p.add_argument("--physics-impl", default=None, choices=flags.PHYSICS_IMPLS[1:])
  p.add_argument("--out", type=flags.out_path, default=Path("benchmarks/out"))
  p.add_argument("--results", type=Path, default=None)
  p.add_argument("--climbable-cache", type=Path, default=None, metavar="FILE.npy",
                 help="keep the climbable subset here for the next run on the same suite "
                      "and robot (one per call of a GPU script)")
  flags.add_variant_flags(p)
  a = p.parse_args()
  outdir.check_appendable(a.results)  # Before the claim: a refusal leaves no dir.
  outdir.check_appendable(a.climbable_cache, "--climbable-cache")
  outdir.claim(a.out, "benchmarks")  # Before any work; never a user's dir.
  cfg, agent = flags.variant_config(a, task.EnvConfig(state=spec.PRESETS[a.state_spec],
                                                    schedule="mixed"))
  probe = heldout_probe.Probe(cfg, a.backend, a.heldout_stairs, impl=a.physics_impl, agent=agent)
  t0 = time.perf_counter()
  climbable = (_climbable(probe.rows, a.climbable_cache) if a.climbable_cache
               else heldout.climbable(probe.rows))
  print(f"held-out suite: {probe.n} stairs, {int(climbable.sum())} climbable "
        f"({time.perf_counter() - t0:.0f} s, C MuJoCo)", flush=True)
  trainer = backends.make_backend(cfg, a.backend, a.num_envs, impl=a.physics_impl, agent=agent)
  carry = trainer.init(jax.random.PRNGKey(0))
  t_train, compile_s, rows, marks = 0.0, None, [], {}
  next_eval, ep1000 = a.eval_every, None
  while t_train < a.budget_s:
    t0 = time.perf_counter()
    carry, _ = trainer.run(carry, 50)
    jax.block_until_ready(carry.train)
    dt = time.perf_counter() - t0
    if compile_s is None:
      compile_s, first = dt, dt  # Refined below with a steady chunk.
    elif len(rows) == 0 and "steady" not in marks:
      marks["steady"] = dt
      compile_s = max(first - dt, 0.0)
    t_train += dt
    if ep1000 is None and int(carry.train.counters.episodes) >= 1000:
      ep1000 = t_train
    if t_train >= next_eval or t_train >= a.budget_s:
      next_eval += a.eval_every
      passed = probe.passed(agent.table(carry.train.agent))
      ok = float(passed.mean())
      ok_easy = float(passed[climbable].mean()) if climbable.any() else float("nan")
      row = dict(train_s=round(t_train, 1), train_s_no_compile=round(t_train - compile_s, 1),
                 episodes=int(carry.train.counters.episodes), held_out_success=round(ok, 3),
                 held_out_success_climbable=round(ok_easy, 3))
      print(row, flush=True)
      rows.append(row)
      common.write_csv(a.out / "time_to_skill.csv", [row])  # Row by row: a cut run keeps them.
      for target in (0.90, 0.95):
        for key, val in (("all", ok), ("climbable", ok_easy)):
          marks.setdefault(f"{key}_{int(target * 100)}", None)
          if marks[f"{key}_{int(target * 100)}"] is None and val >= target:
            marks[f"{key}_{int(target * 100)}"] = (row["train_s"], row["train_s_no_compile"])
  summary = dict(backend=a.backend, num_envs=a.num_envs, compile_s=round(compile_s, 1),
                 s_to_1000_episodes=round(ep1000, 1) if ep1000 else "not reached",
                 s_to_1000_episodes_no_compile=round(ep1000 - compile_s, 1) if ep1000 else "-",
                 # From a cold start the first 1000 wait for one episode's length; the steady
                 # rate between the first and last evaluation is what training time scales with.
                 s_per_1000_episodes_steady=steady_s_per_1000(rows),
                 **{f"s_to_{k}": (f"{v[0]} ({v[1]} w/o compile)" if v else "not reached")
                    for k, v in marks.items() if k != "steady"},
                 final_success=rows[-1]["held_out_success"],
                 final_success_climbable=rows[-1]["held_out_success_climbable"],
                 climbable=f"{int(climbable.sum())} of {probe.n}")
  print(summary)
  common.plot(a.out / "time_to_skill.png", rows, "train_s",
              ["held_out_success", "held_out_success_climbable"], "held-out success", "success")
  if a.results:
    common.append_results(a.results, f"time to skill ({a.backend})", [summary])


if __name__ == "__main__":
  errors.run(main)
