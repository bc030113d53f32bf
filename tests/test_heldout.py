"""The held-out suite and the learning curve train logs on it (issue 19)."""

import json
import subprocess
import sys

import numpy as np
import pytest

from mjx_flipper import heldout, spec


def test_heldout_stairs_are_reproducible_and_not_trainings():
  a, b = heldout.stairs(5, seed=0), heldout.stairs(5, seed=0)
  assert a == b and len(a) == 10
  assert heldout.stairs(5, seed=1) != a
  assert [d for d, _, _ in a] == ["climb"] * 5 + ["descend"] * 5
  assert all(0.0 <= r <= 0.3 and 0.15 <= t <= 0.2 for _, r, t in a)
  # Training draws from jax.random with its seed; the suite from NumPy's stream: the first
  # training stairs of seed 0 are not among the suite's.
  import jax

  from mjx_flipper import randomize, task
  train = randomize.sample_stairs(task.EnvConfig(), jax.random.PRNGKey(0), 10, 0)
  rises = set(np.round(np.asarray(train.rise), 4))
  assert not rises & {round(r, 4) for _, r, _ in a}


def test_summary_by_slope_with_the_climbable_subset():
  runs = [dict(slope=10.0, fixed45=True, untrained=True, greedy=True, best_of_K=True, oracle=True),
          dict(slope=40.0, fixed45=False, untrained=False, greedy=True, best_of_K=True,
               oracle=True),
          dict(slope=40.0, fixed45=False, untrained=False, greedy=False, best_of_K=True,
               oracle=True),
          dict(slope=60.0, fixed45=False, untrained=False, greedy=False, best_of_K=False,
               oracle=False)]
  rows = {r["slope"]: r for r in heldout.summary(runs)}
  assert rows["0-20 deg"]["greedy"] == "1.00" and rows["35-45 deg"]["stairs"] == 2
  assert rows["35-45 deg"]["greedy"] == "0.50" and rows["35-45 deg"]["best_of_K"] == "1.00"
  assert rows["all"]["greedy"] == "0.50"
  assert rows["all"]["greedy_on_climbable"] == "0.67 (3)"  # 2 of the 3 climbable stairs.
  assert rows["55-64 deg"]["greedy_on_climbable"] == "-"


@pytest.mark.slow
def test_eval_heldout_runs_every_policy_and_the_oracle_covers_them(tmp_path):
  from mjx_flipper import checkpoint, task
  q = np.zeros((spec.TINY.n_states, spec.N_ACTIONS), np.float32)
  q[:, spec.action_of(20.0, 0.0)] = 1.0  # A table that always asks for 20/0.
  run = tmp_path / "run"
  checkpoint.save_table(run, q, task.EnvConfig(state=spec.TINY))
  res = subprocess.run([sys.executable, "-m", "mjx_flipper.eval", "--checkpoint", str(run),
                        "--envs", "heldout", "--heldout-stairs", "2", "--tries", "1",
                        "--out", str(tmp_path / "e")], capture_output=True, text=True,
                       timeout=600)
  assert res.returncode == 0, res.stderr[-1500:]
  rows = json.loads((tmp_path / "e" / "heldout.json").read_text())
  assert rows[-1]["slope"] == "all" and rows[-1]["stairs"] == 4
  runs = heldout.read_runs(tmp_path / "e" / "heldout_runs.csv")
  assert len(runs) == 4
  for r in runs:
    assert r["oracle"] >= max(r[p] for p in heldout.POLICIES[:-1])
  assert [(r["direction"], r["rise"], r["tread"]) for r in runs] == [
      (d, round(rise, 4), round(tread, 4)) for d, rise, tread in heldout.stairs(2)]
  # The table always holds 20/0: its greedy runs are the fixed 20/0 pose's.
  from mjx_flipper import sim
  for r, row in zip(runs, heldout.stairs(2)):
    assert r["greedy"] == heldout.passes(heldout.stair_of(row), sim.fixed(20.0, 0.0))


def test_read_runs_refuses_a_malformed_file_in_one_line(tmp_path):
  bad = tmp_path / "heldout_runs.csv"
  bad.write_text("direction,rise,tread,slope,greedy\nclimb,high,0.2,40,True\n")
  with pytest.raises(SystemExit, match="cannot read held-out runs"):
    heldout.read_runs(bad)


@pytest.mark.slow
def test_train_logs_a_heldout_learning_curve(tmp_path):
  out = tmp_path / "run"
  res = subprocess.run([sys.executable, "-m", "mjx_flipper.train", "--backend", "cpu",
                        "--num-envs", "8", "--episodes", "40", "--state-spec", "tiny",
                        "--heldout-every", "20", "--heldout-stairs", "2", "--no-progress",
                        "--out", str(out)], capture_output=True, text=True, timeout=600)
  assert res.returncode == 0, res.stderr[-1500:]
  lines = (out / "heldout.csv").read_text().splitlines()
  assert lines[0] == "episode,heldout_success,stairs,wall_s" and len(lines) >= 3
  eps = [int(x.split(",")[0]) for x in lines[1:]]
  assert eps == sorted(eps) and eps[0] >= 20
  assert all(0.0 <= float(x.split(",")[1]) <= 1.0 and x.split(",")[2] == "4" for x in lines[1:])


def _jax_platforms(_):
  import os
  return os.environ.get("JAX_PLATFORMS")


@pytest.mark.slow
def test_suite_workers_keep_jax_on_the_cpu_and_the_parent_is_untouched():
  import os
  before = os.environ.get("JAX_PLATFORMS")
  with heldout._pool(2) as pool:
    assert pool.map(_jax_platforms, range(2)) == ["cpu", "cpu"]
  assert os.environ.get("JAX_PLATFORMS") == before
