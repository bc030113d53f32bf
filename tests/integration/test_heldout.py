"""The held-out suite and the learning curve train logs on it."""

import json
import subprocess
import sys

import numpy as np
import pytest

from mjx_flipper.core import spec
from mjx_flipper.evaluation import heldout, heldout_report
from mjx_flipper.io import errors
from terrains import families


def test_heldout_stairs_are_reproducible_by_cell_and_not_trainings():
  a, b = heldout.stairs(5, seed=0), heldout.stairs(5, seed=0)
  assert a == b and len(a) == 5 * len(heldout.cells())
  assert heldout.stairs(5, seed=1) != a
  assert [(r.family, r.direction) for r in a[::5]] == heldout.cells()
  # steps and ledges up, drops down, kerbs / building / random both ways.
  assert len(heldout.cells()) == 9
  # A cell's stairs do not depend on which other cells the suite has.
  assert heldout.stairs(5, names=("kerbs",)) == [r for r in a if r.family == "kerbs"]
  for r in a:
    fam = families.FAMILIES[r.family]
    assert fam.rise[0] <= r.rise <= fam.rise[1] and fam.steps[0] <= r.n_steps <= fam.steps[1]
    assert heldout.stair_of(r).n_steps == r.n_steps
  # Training draws from jax.random with its seed; the suite from NumPy's stream: the first
  # training stairs of seed 0 are not among the suite's.
  import jax

  from mjx_flipper.core import randomize, task, world
  cfg = task.EnvConfig(terrain="mix", world=world.WorldConfig(n_boxes=10))
  train = randomize.sample_stairs(cfg, jax.random.PRNGKey(0), 40, 0)
  assert not set(np.round(np.asarray(train.rise), 4)) & {r.rise for r in a}


def test_summary_names_the_best_single_pose_and_each_familys_own(suite_row):
  runs = [suite_row("steps", "climb", 0.15, {"40/0", "20/0"}, True),
          suite_row("steps", "climb", 0.35, set(), True, sequence=True),   # Only flipper control.
          suite_row("steps", "climb", 0.45, set(), False),                 # Nothing climbs it.
          suite_row("random", "climb", 0.10, {"0/0"}, True),
          suite_row("random", "descend", 0.10, {"0/0", "40/0"}, True)]
  s = heldout_report.summary(runs)
  g = s["goals"]
  # 40/0 passes 2 of 5 (as 0/0 does; 40/0 comes first in POSES), greedy 4, the oracle 4.
  assert g["best_single_pose"] == "40/0" and g["best_single_pose_success"] == 0.4
  assert g["greedy"] == 0.8 and g["oracle"] == 0.8 and g["greedy_over_oracle"] == 1.0
  assert g["per_family"]["random"] == dict(stairs=2, greedy=2, family_pose="0/0",
                                           family_pose_passes=2)
  assert g["per_family"]["steps"]["family_pose"] == "40/0"
  fam = {r["family"]: r for r in s["families"]}
  assert fam["random"]["single_pose"] == 0.5 and fam["random"]["family_pose"] == 1.0
  assert fam["all"]["stairs"] == 5 and fam["all"]["greedy"] == 0.8
  cells = {(r["family"], r["direction"], r["rise"]): r for r in s["cells"]}
  assert cells[("steps", "climb", "0.30-0.40")]["oracle"] == 1.0
  assert cells[("steps", "climb", "0.30-0.40")]["single_pose"] == 0.0
  assert cells[("steps", "climb", "0.40-0.50")]["oracle"] == 0.0
  # The ride: the stairs both greedy and 40/0 pass (the first and the last), E of 40/0 = 10.
  assert s["smoothness"] == dict(stairs=2, pose="40/0", greedy_E=5.0, pose_E=10.0,
                                 greedy_V=0.5, pose_V=1.0)


def test_the_report_names_each_place_a_fixed_pose_beats_the_table(suite_row):
  # The table passes the one 0.35 m step a pose does not, but loses two random stairs 0/0
  # passes: it still beats 40/0 over the suite (3 vs 2 of 5), but not 0/0 on random (0 vs 2).
  runs = [suite_row("steps", "climb", 0.15, {"40/0"}, True),
          suite_row("steps", "climb", 0.35, set(), True, sequence=True),
          suite_row("steps", "climb", 0.20, {"40/0"}, True),
          suite_row("random", "climb", 0.10, {"0/0"}, False),
          suite_row("random", "descend", 0.10, {"0/0"}, False)]
  lines = heldout_report.shortfalls(heldout_report.summary(runs)["goals"])
  assert lines == ["on random the table passes 0 of 2, flippers held at 0/0 2"]
  assert "**Below a fixed pose**: on random" in heldout_report.report(heldout_report.summary(runs))
  # Losing one stair of 20 to a family's pose is within the margin; of the suite, it is not.
  runs = [suite_row("steps", "climb", 0.15, {"40/0"}, k > 0) for k in range(20)]
  assert heldout_report.shortfalls(heldout_report.summary(runs)["goals"]) == [
      "the table passes 19 of 20 stairs, fewer than flippers held at 40/0 (20)"]
  runs = [suite_row("steps", "climb", 0.15, {"40/0"}, True) for _ in range(20)]
  assert heldout_report.shortfalls(heldout_report.summary(runs)["goals"]) == []
  assert "Below a fixed pose" not in heldout_report.report(heldout_report.summary(runs))


def test_baselines_are_reused_only_for_the_same_suite(tmp_path):
  rows = heldout.stairs(1, names=("drops",))
  base = [{p: True for p in heldout.BASELINES}]
  path = tmp_path / "b.csv"
  heldout_report.write_baselines(rows, base, path)
  assert heldout_report.read_baselines(rows, path) == base
  assert heldout_report.read_baselines(heldout.stairs(1, seed=2, names=("drops",)), path) is None
  assert heldout_report.read_baselines(rows, tmp_path / "none.csv") is None


@pytest.mark.slow
def test_eval_heldout_runs_every_policy_and_the_oracle_covers_them(tmp_path):
  from mjx_flipper.core import task
  from mjx_flipper.training import checkpoint, policy_files
  q = np.zeros((spec.TINY.n_states, spec.N_ACTIONS), np.float32)
  q[:, spec.action_of(20.0, 0.0)] = 1.0  # A table that always asks for 20/0.
  run = tmp_path / "run"
  policy_files.save_table(run, q, task.EnvConfig(state=spec.TINY))
  res = subprocess.run([sys.executable, "-m", "mjx_flipper.eval", "--checkpoint", str(run),
                        "--envs", "heldout", "--heldout-stairs", "1", "--tries", "1",
                        "--heldout-families", "steps,kerbs", "--out", str(tmp_path / "e")],
                       capture_output=True, text=True, timeout=600)
  assert res.returncode == 0, res.stderr[-1500:]
  summ = json.loads((tmp_path / "e" / "heldout.json").read_text())
  assert summ["goals"]["stairs"] == 3 and "best single fixed pose" in res.stdout
  # Rates are stored as numbers, not as the Markdown's text.
  assert all(isinstance(r[c], float) for r in summ["families"] + summ["cells"]
             for c in ("fixed45", "greedy", "oracle"))
  assert f"wrote {tmp_path / 'e'}/heldout.md" in res.stdout  # Says where it wrote.
  runs = heldout_report.read_runs(tmp_path / "e" / "heldout_runs.csv")
  rows = heldout.stairs(1, names=("steps", "kerbs"))
  assert [heldout.Row(*(r[k] for k in heldout.ROW_FIELDS)) for r in runs] == rows
  for r in runs:
    assert r["oracle"] == any(r[p] for p in heldout.BASELINES + heldout.TABLE_POLICIES)
    # The table always holds 20/0 (after a first tick at 0/0): it passes where 20/0 does.
    assert r["greedy"] == r["20/0"]


def test_read_runs_refuses_a_malformed_file_in_one_line(tmp_path):
  bad = tmp_path / "heldout_runs.csv"
  bad.write_text("family,direction,n_steps,rise,tread,greedy\nsteps,climb,1,high,0.3,True\n")
  with pytest.raises(errors.InputError, match="cannot read held-out runs"):
    heldout_report.read_runs(bad)


def test_a_due_probe_waits_while_the_probes_have_taken_more_than_their_share():
  from mjx_flipper.training.training_run import probe_due
  assert not probe_due(199, 200, 0.0, 10.0, 0.25)  # Not yet 200 episodes.
  assert probe_due(200, 200, 0.0, 10.0, 0.25)  # The first: no probe time yet.
  assert probe_due(400, 400, 6.0, 24.0, 0.25)  # 6 s of 24: exactly a quarter.
  assert not probe_due(400, 400, 6.0, 23.9, 0.25)  # Just over: wait a chunk.
  assert probe_due(400, 400, 6.0, 6.0, 1.0)  # Share 1: every due probe runs.
  assert not probe_due(400, 400, 6.0, 1e6, 0.0)  # Share 0: only the first.


def _train_with_probes(out, *flags):
  res = subprocess.run([sys.executable, "-m", "mjx_flipper.train", "--backend", "cpu",
                        "--num-envs", "8", "--episodes", "40", "--state-spec", "tiny",
                        "--heldout-every", "20", "--heldout-stairs", "1", "--no-progress",
                        *flags, "--out", str(out)], capture_output=True, text=True, timeout=600)
  assert res.returncode == 0, res.stderr[-1500:]
  return res.stdout, (out / "heldout.csv").read_text().splitlines()


@pytest.mark.slow
def test_train_logs_a_heldout_learning_curve(tmp_path):
  stdout, lines = _train_with_probes(tmp_path / "run", "--heldout-share", "1")
  assert lines[0] == "episode,heldout_success,stairs,wall_s" and len(lines) >= 3
  eps = [int(x.split(",")[0]) for x in lines[1:]]
  assert eps == sorted(eps) and eps[0] >= 20
  assert all(0.0 <= float(x.split(",")[1]) <= 1.0 and x.split(",")[2] == "2" for x in lines[1:])
  assert "s of it held-out probes)" in stdout
  # A share the first probe alone exceeds (it takes far more than 0.1 % of the run): one row.
  _, lines = _train_with_probes(tmp_path / "thin", "--heldout-share", "0.001")
  assert len(lines) == 2 and int(lines[1].split(",")[0]) >= 20
  # The probes run with learning off: fewer of them train the same table.
  from mjx_flipper.training import checkpoint, policy_files
  np.testing.assert_array_equal(policy_files.load_q_table(tmp_path / "run")[0],
                                policy_files.load_q_table(tmp_path / "thin")[0])


def _jax_platforms(_):
  import os
  return os.environ.get("JAX_PLATFORMS")


@pytest.mark.slow
def test_suite_workers_keep_jax_on_the_cpu_and_the_parent_is_untouched():
  import os
  before = os.environ.get("JAX_PLATFORMS")
  with heldout.pool(2) as pool:
    assert pool.map(_jax_platforms, range(2)) == ["cpu", "cpu"]
  assert os.environ.get("JAX_PLATFORMS") == before
