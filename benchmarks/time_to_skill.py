"""Wall-clock until the learned table is good on held-out stairs, and to the paper's 1000 episodes.

  python benchmarks/time_to_skill.py --backend mjx --num-envs 4096 --budget-s 240

Trains (mixed climb/descend, random stairs, paper spec); every --eval-every s it freezes the
table and runs it greedily on --eval-envs held-out stairs (a PRNG stream the training never
uses), one episode each. Reports success overall and on the stairs of at most 40 deg slope
(the fixed-flipper robot never climbed steeper ones in our sweeps, see DESIGN-FACTS), and the
first time each reaches 90 % and 95 %, with and without compile time. Evaluation time is not
counted as training time.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import common
import jax
import jax.numpy as jnp
import numpy as np

from mjx_flipper import backends, learner, spec

CLIMBABLE_DEG = 40.0


def held_out_success(backend, carry0, q, max_ticks: int) -> tuple[float, float]:
  # Copies: the backends donate their carry, and neither the start nor training's table may go.
  fresh = jax.tree.map(lambda x: jnp.array(x, copy=True), carry0)
  carry = fresh._replace(train=fresh.train._replace(q=jnp.array(q, copy=True)))
  n = backend.n
  first = {}
  stair_of = {}
  for _ in range(0, max_ticks, 50):
    carry, ep = backend.run(carry, 50)
    ep = jax.device_get(ep)
    for t, e in zip(*np.nonzero(ep.done)):
      if e not in first:
        first[e] = bool(ep.success[t, e])
        stair_of[e] = (float(ep.rise[t, e]), float(ep.tread[t, e]))
    if len(first) == n:
      break
  ok = np.array([first.get(e, False) for e in range(n)])
  slope = np.array([np.degrees(np.arctan2(*stair_of.get(e, (1.0, 0.0)))) for e in range(n)])
  easy = slope <= CLIMBABLE_DEG
  return float(ok.mean()), float(ok[easy].mean()) if easy.any() else float("nan")


def steady_s_per_1000(rows: list[dict]) -> float | str:
  """Seconds per 1000 episodes between the first and the last evaluation row."""
  if len(rows) < 2 or rows[-1]["episodes"] == rows[0]["episodes"]:
    return "-"
  dt = rows[-1]["train_s"] - rows[0]["train_s"]
  return round(1000 * dt / (rows[-1]["episodes"] - rows[0]["episodes"]), 1)


def main() -> None:
  p = argparse.ArgumentParser()
  p.add_argument("--backend", choices=("mjx", "cpu"), default="mjx")
  p.add_argument("--num-envs", type=common.positive_int, default=4096)
  p.add_argument("--eval-envs", type=common.positive_int, default=512)
  p.add_argument("--eval-every", type=common.positive_float, default=30.0, help="s of training between evals")
  p.add_argument("--budget-s", type=common.positive_float, default=240.0, help="training wall-clock budget")
  p.add_argument("--state-spec", default="paper", choices=tuple(spec.PRESETS))
  p.add_argument("--out", type=Path, default=Path("benchmarks/out"))
  p.add_argument("--results", type=Path, default=None)
  a = p.parse_args()
  cfg = learner.EnvConfig(state=spec.PRESETS[a.state_spec], schedule="mixed")
  eval_cfg = learner.EnvConfig(state=cfg.state, schedule="mixed", learn=False, greedy=True)
  trainer = backends.make_backend(cfg, a.backend, a.num_envs)
  evaluator = backends.make_backend(eval_cfg, a.backend, a.eval_envs)
  eval_start = evaluator.init(jax.random.PRNGKey(10_000))  # Never used by training.
  carry = trainer.init(jax.random.PRNGKey(0))
  t_train, compile_s, rows, marks = 0.0, None, [], {}
  next_eval, ep1000 = a.eval_every, None
  while t_train < a.budget_s:
    t0 = time.perf_counter()
    carry, _ = trainer.run(carry, 50)
    jax.block_until_ready(carry.train.q)
    dt = time.perf_counter() - t0
    if compile_s is None:
      compile_s, first = dt, dt  # Refined below with a steady chunk.
    elif len(rows) == 0 and "steady" not in marks:
      marks["steady"] = dt
      compile_s = max(first - dt, 0.0)
    t_train += dt
    if ep1000 is None and int(carry.train.episodes) >= 1000:
      ep1000 = t_train
    if t_train >= next_eval or t_train >= a.budget_s:
      next_eval += a.eval_every
      ok, ok_easy = held_out_success(evaluator, eval_start, carry.train.q, 400)
      row = dict(train_s=round(t_train, 1), train_s_no_compile=round(t_train - compile_s, 1),
                 episodes=int(carry.train.episodes), held_out_success=round(ok, 3),
                 held_out_success_le40deg=round(ok_easy, 3))
      print(row, flush=True)
      rows.append(row)
      common.write_csv(a.out / "time_to_skill.csv", [row])  # Row by row: a cut run keeps them.
      for target in (0.90, 0.95):
        for key, val in (("all", ok), ("le40deg", ok_easy)):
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
                 final_success_le40deg=rows[-1]["held_out_success_le40deg"])
  print(summary)
  common.plot(a.out / "time_to_skill.png", rows, "train_s",
              ["held_out_success", "held_out_success_le40deg"], "held-out success", "success")
  if a.results:
    common.append_results(a.results, f"time to skill ({a.backend})", [summary])


if __name__ == "__main__":
  main()
