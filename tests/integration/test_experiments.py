"""Smoke test of the experiments' --quick modes: they run end to end and write their outputs."""

import csv
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.slow  # Every test here starts CLIs or long MJX runs.

ROOT = Path(__file__).resolve().parents[2]


def _run(script, *args):
  res = subprocess.run([sys.executable, str(ROOT / "experiments" / script), *args],
                       capture_output=True, text=True, timeout=1200, cwd=ROOT)
  assert res.returncode == 0, res.stderr[-2000:]
  return res


def test_quick_reproduction_and_generalization_map(tmp_path):
  out = tmp_path / "paper"
  _run("reproduce_paper.py", "--quick", "--episodes", "30", "--out", str(out))
  for f in ("fig8_learning_curves.png", "table2.md", "table2.csv", "table3.md", "table3.csv",
            "fig21_angular_velocity.png", "fig22_distribution.png", "REPORT.md"):
    assert (out / f).is_file(), f
  rows = list(csv.DictReader((out / "table2.csv").open()))
  assert {(r["environment"], r["direction"]) for r in rows} == {
      (e, d) for e in ("single-step", "multi-step", "lidar") for d in ("climb", "descend")}
  single = next(r for r in rows if (r["environment"], r["direction"]) == ("single-step", "climb"))
  assert single["fixed"] == "0/2"  # The preset is built so that fixed 45 deg fails.
  gmap = tmp_path / "map"
  _run("generalization_map.py", "--quick", "--checkpoint", str(out / "seed0"), "--out",
       str(gmap))
  grid = list(csv.DictReader((gmap / "grid.csv").open()))
  assert len(grid) == 3 * 3 * 2 * 2
  assert (gmap / "map_success.png").is_file() and (gmap / "lidar_noise.csv").is_file()


def test_every_learning_study_variant_is_a_valid_training_config():
  sys.path.insert(0, str(ROOT / "experiments"))
  import learning_study

  from mjx_flipper.training import policy_files, run_config, training_run
  seen = set()
  for name, variant in learning_study.VARIANTS.items():
    config = training_run.new_config(backend="cpu", **variant(400))
    cfg, agent = run_config.env_config_from(config), run_config.agent_from(config)
    seen.add((config["state_spec"], agent, cfg.reward))
    if name == "tiny+T-anneal":
      q = agent.config
      assert (q.temperature, q.temperature_end, q.anneal_episodes) == (1.0, 0.05, 200)
    if name == "tiny+goal-bonus":
      assert cfg.reward.goal_bonus == 10 and not learning_study.PAPER_REWARD[name]
  assert len(seen) == len(learning_study.VARIANTS)  # No two variants train alike.


def test_the_learning_study_scores_a_mix_on_the_suite_and_the_mix_s_own_families():
  sys.path.insert(0, str(ROOT / "experiments"))
  import learning_study

  from mjx_flipper.evaluation import heldout
  from terrains import families
  try:
    import steep_stairs  # noqa: F401  (registers mix-steep)
    assert learning_study.suite_families("mix") == heldout.SUITE_FAMILIES
    assert learning_study.suite_families("drops") == heldout.SUITE_FAMILIES
    assert learning_study.suite_families("mix-steep") == (*heldout.SUITE_FAMILIES, "steep")
    assert learning_study.suite_families("steep") == (*heldout.SUITE_FAMILIES, "steep")
  finally:
    sys.modules.pop("steep_stairs", None)
    families.MIXES.pop("mix-steep", None)


def test_score_tables_scores_each_table_on_one_suite_and_reuses_what_it_scored(tmp_path):
  from mjx_flipper.core import spec, task
  from mjx_flipper.evaluation import heldout_report
  from mjx_flipper.training import policy_files
  q = np.zeros((spec.TINY.n_states, spec.N_ACTIONS), np.float32)
  q[:, spec.action_of(40.0, 0.0)] = 1.0  # Holds 40/0 (after a first tick at 0/0).
  policy_files.save_table(tmp_path / "pose40", q, task.EnvConfig(state=spec.TINY))
  policy_files.save_table(tmp_path / "untrained", 0 * q, task.EnvConfig(state=spec.TINY))
  out = tmp_path / "scores"
  args = (str(tmp_path / "pose40"), str(tmp_path / "untrained"), "--heldout-stairs", "1",
          "--heldout-families", "steps", "kerbs", "--second", "drops", "--second-stairs", "1",
          "--lidar-starts", "1", "--out", str(out))
  res = _run("score_tables.py", *args)
  assert res.stdout.count("fixed and scripted policies") == 2  # Once per set, not per table.
  rows = {r["table"]: r for r in csv.DictReader((out / "summary.tsv").open(), delimiter="\t")}
  assert set(rows) == {"pose40", "untrained"}
  for name in rows:
    runs = heldout_report.read_runs(out / name / "heldout" / "heldout_runs.csv")
    assert len(runs) == 3 and rows[name]["heldout_stairs"] == "3"
    assert float(rows[name]["heldout_greedy"]) == pytest.approx(
        sum(r["greedy"] for r in runs) / 3, abs=1e-3)
    assert rows[name]["steps_passes"] == f"{sum(r['greedy'] for r in runs[:1])}/1"
    second = heldout_report.read_runs(out / name / "heldout_drops" / "heldout_runs.csv")
    assert rows[name]["second_greedy"] == str(sum(r["greedy"] for r in second))
  # The LiDAR column is the climb (the stair 40/0 climbs), as eval runs it.
  from mjx_flipper.evaluation import paper
  climbs = paper.run_cell("lidar", "climb", "auto", 0, (q, spec.TINY))["success"]
  assert rows["pose40"]["lidar_climbs"] == f"{int(climbs)}/1"
  for r in heldout_report.read_runs(out / "pose40" / "heldout" / "heldout_runs.csv"):
    assert r["greedy"] == r["40/0"]  # The table is the fixed pose, so it scores as one.
  for r in heldout_report.read_runs(out / "untrained" / "heldout" / "heldout_runs.csv"):
    assert r["greedy"] == r["untrained"]
  # Again: every table and both sets' baselines are reused; nothing is scored anew.
  res = _run("score_tables.py", *args)
  assert "policies" not in res.stdout and "runs of the table" not in res.stdout
  # Another table of the same name is scored anew, not given the first one's scores.
  policy_files.save_table(tmp_path / "b" / "untrained", q, task.EnvConfig(state=spec.TINY))
  res = _run("score_tables.py", str(tmp_path / "b" / "untrained"), *args[2:])
  for r in heldout_report.read_runs(out / "untrained" / "heldout" / "heldout_runs.csv"):
    assert r["greedy"] == r["40/0"]
  # A table that is not one: one line, exit 2, and --out untouched.
  before = sorted(p.name for p in out.rglob("*"))
  res = subprocess.run([sys.executable, str(ROOT / "experiments" / "score_tables.py"),
                        str(tmp_path / "nothing"), "--out", str(out)],
                       capture_output=True, text=True, timeout=300, cwd=ROOT)
  assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1, res.stderr
  assert sorted(p.name for p in out.rglob("*")) == before


def test_score_tables_on_the_validation_stream_scores_stairs_apart_from_the_suite(
    tmp_path, monkeypatch):
  sys.path.insert(0, str(ROOT / "experiments"))
  import score_tables

  from mjx_flipper.core import spec, task
  from mjx_flipper.evaluation import heldout, heldout_report
  from mjx_flipper.training import policy_files
  q = np.zeros((spec.TINY.n_states, spec.N_ACTIONS), np.float32)
  q[:, spec.action_of(40.0, 0.0)] = 1.0
  policy_files.save_table(tmp_path / "pose40", q, task.EnvConfig(state=spec.TINY))
  out = tmp_path / "scores"
  monkeypatch.setattr(sys, "argv", ["score_tables.py", str(tmp_path / "pose40"), "--stream",
                                    "validation", "--heldout-stairs", "1", "--heldout-families",
                                    "kerbs", "--out", str(out)])
  score_tables.main()
  row, = csv.DictReader((out / "summary.tsv").open(), delimiter="\t")
  assert row["validation_stairs"] == "2" and row["lidar_climbs"] == ""  # No LiDAR climb.
  runs = heldout_report.read_runs(out / "pose40" / "validation" / "heldout_runs.csv")
  got = [heldout.Row(*(r[k] for k in heldout.ROW_FIELDS)) for r in runs]
  assert got == heldout.stairs(1, names=("kerbs",), stream=heldout.VALIDATION_STREAM)
  assert not set(got) & set(heldout.stairs(10, names=("kerbs",)))  # None of the test suite's.
  assert all(r["greedy"] == r["40/0"] for r in runs)
  assert (out / "validation_baselines.csv").is_file() and not (out / "pose40" / "heldout").exists()


def test_learning_study_trains_on_a_family_and_scores_on_its_suite(tmp_path):
  out = tmp_path / "study"
  _run("learning_study.py", "--episodes", "16", "--num-envs", "8", "--terrain", "drops",
       "--heldout-families", "drops", "--heldout-stairs", "2", "--variants", "step",
       "--out", str(out))
  rows = list(csv.DictReader((out / "study.csv").open()))
  assert [r["variant"] for r in rows] == ["step"] and rows[0]["terrain"] == "drops"
  assert rows[0]["stairs"] == "2" and 0.0 <= float(rows[0]["greedy"]) <= 1.0
  pose, share = rows[0]["best_single_pose"].split()
  assert pose.count("/") == 1 and float(share) <= float(rows[0]["oracle"])
  base = (out / "heldout_baselines.csv").read_text().splitlines()
  assert base[0].startswith("family,direction,n_steps,rise,tread") and len(base) == 3
  # Run again: the trained variant and the suite's baselines are reused, not redone.
  res = _run("learning_study.py", "--episodes", "16", "--num-envs", "8", "--terrain", "drops",
             "--heldout-families", "drops", "--heldout-stairs", "2", "--variants", "step",
             "--out", str(out))
  assert "fixed and scripted policies" not in res.stdout
  # Extended by another variant: study.csv keeps the first one beside it.
  _run("learning_study.py", "--episodes", "16", "--num-envs", "8", "--terrain", "drops",
       "--heldout-families", "drops", "--heldout-stairs", "2", "--variants", "tiny",
       "--out", str(out))
  rows = list(csv.DictReader((out / "study.csv").open()))
  assert sorted(r["variant"] for r in rows) == ["step", "tiny"]
  # A variant trained with other settings is not reused under its name: refused, kept.
  before = (out / "study.csv").read_text()
  res = _refused_study("24", out)
  assert res.returncode != 0 and "holds a run with episodes 16" in res.stderr, res.stderr
  assert (out / "study.csv").read_text() == before
  # A study.csv that is not one: one line before any work, the file kept.
  (out / "study.csv").write_text("garbage\x00,\n1,2\n")
  res = _refused_study("16", out)
  assert res.returncode != 0 and "is not this study's" in res.stderr, res.stderr
  assert "Traceback" not in res.stderr


def _refused_study(episodes, out):
  """learning_study's drops study into `out`, expected to be refused (not asserted here)."""
  return subprocess.run([sys.executable, str(ROOT / "experiments" / "learning_study.py"),
                         "--episodes", episodes, "--num-envs", "8", "--terrain", "drops",
                         "--heldout-families", "drops", "--heldout-stairs", "2",
                         "--variants", "step", "--out", str(out)],
                        capture_output=True, text=True, timeout=600, cwd=ROOT)


def test_the_seed_spread_gives_min_median_max_and_counts_tables_below_a_pose(tmp_path, suite_row):
  sys.path.insert(0, str(ROOT / "experiments"))
  import seed_spread

  from mjx_flipper.evaluation import heldout_report
  # Two 20-stair families: 40/0 passes every steps stair; 0/0 every random one. Table a
  # passes all but one random stair (within one in 20), table b loses two steps stairs.
  scores = tmp_path / "scores"
  for name, lost_steps, lost_random in (("t_a", 0, 1), ("t_b", 2, 0), ("u_c", 0, 0)):
    runs = [suite_row("steps", "climb", 0.1, {"40/0"}, k >= lost_steps) for k in range(20)]
    runs += [suite_row("random", "climb", 0.1, {"0/0"}, k >= lost_random) for k in range(20)]
    heldout_report.write(runs, scores / name / "heldout")
  out = tmp_path / "spread.md"
  assert seed_spread.main([str(scores), "--group", "tables t=t_", "--out", str(out)]) == 0
  rows = {ln.split(" | ")[0].strip("| "): ln.split(" | ") for ln in out.read_text().splitlines()}
  assert rows["steps"][-1].strip(" |") == "0.90 / 0.950 / 1.00 (1 of 2)"
  assert rows["random"][-1].strip(" |") == "0.95 / 0.975 / 1.00 (0 of 2)"
  # The whole suite: 40/0 passes 20 of 40; the tables pass 39 and 38: none below it.
  assert rows["all"][-1].strip(" |") == "0.95 / 0.962 / 0.97 (0 of 2)"
  res = subprocess.run([sys.executable, str(ROOT / "experiments" / "seed_spread.py"),
                        str(scores), "--group", "t=t_", "--out", str(out)],
                       capture_output=True, text=True)
  assert res.returncode != 0 and "exists" in res.stderr and len(res.stderr.splitlines()) == 1


def test_the_exploration_study_trains_a_population_per_temperature(tmp_path):
  out = tmp_path / "study"
  env = {**os.environ, "BACKEND": "cpu", "VALIDATION_STAIRS": "1",
         "EXTRA_FLAGS": "--state-spec tiny --terrain steps"}
  res = subprocess.run(["bash", "experiments/exploration_study.sh", str(out), "2", "2", "2",
                        "0.2", "1"], capture_output=True, text=True, timeout=1200, cwd=ROOT,
                       env=env)
  assert res.returncode == 0, res.stderr[-2000:]
  rows = list(csv.DictReader((out / "runs.csv").open()))
  assert [(r["temperature"], r["member"]) for r in rows] == [
      ("0.2", "0"), ("0.2", "1"), ("1", "0"), ("1", "1")]
  assert all(0.0 <= float(r["validation_success"]) <= 1.0 for r in rows)
  assert sorted(p.name for p in (out / "tables").iterdir()) == [
      "T0.2_m0.npz", "T0.2_m1.npz", "T1_m0.npz", "T1_m1.npz"]
  # Into a directory that holds files: refused, nothing touched.
  again = subprocess.run(["bash", "experiments/exploration_study.sh", str(out), "2", "2", "2",
                          "0.2"], capture_output=True, text=True, timeout=60, cwd=ROOT, env=env)
  assert again.returncode == 2 and "holds files" in again.stderr
