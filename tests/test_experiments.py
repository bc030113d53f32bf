"""Smoke test of the experiments' --quick modes: they run end to end and write their outputs."""

import csv
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # Every test here starts CLIs or long MJX runs.

ROOT = Path(__file__).resolve().parents[1]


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

  from mjx_flipper import checkpoint, training_run
  seen = set()
  for name, variant in learning_study.VARIANTS.items():
    config = training_run.new_config(backend="cpu", **variant(400))
    cfg, agent = checkpoint.env_config_from(config), checkpoint.agent_from(config)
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

  from mjx_flipper import heldout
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
