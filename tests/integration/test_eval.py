"""Evaluation on C MuJoCo: metrics, a hand-made table that climbs, the CLI, MJX parity."""

import itertools
import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_flipper import eval as eval_lib
from mjx_flipper.core import randomize, spec, task
from mjx_flipper.evaluation import metrics, paper, policy
from mjx_flipper.physics import sim
from mjx_flipper.training import mjx_backend, train_tick
from terrains import stairs


def test_angular_velocity_metrics_match_hand_computation():
  roll = np.array([0.0, 1.0, 1.0, 3.0])
  pitch = np.array([0.0, 0.0, 0.0, 4.0])
  omega = metrics.pseudo_angular_velocity(roll, pitch, dt=0.1)
  np.testing.assert_allclose(omega, [10.0, 0.0, np.sqrt(20.0) / 0.1])
  kept = np.array([10.0, np.sqrt(20.0) / 0.1])  # 0 deg/s is filtered out (<= 0.1).
  assert metrics.expectation(omega) == pytest.approx(kept.mean())
  assert metrics.variance(omega) == pytest.approx(((kept - kept.mean()) ** 2).mean())
  assert np.isnan(metrics.expectation([0.0, 0.05]))


def rule_table(st=spec.TINY):
  """A known good rule: front flippers up (40/0) when level, to meet a step's edge; flat (0/0)
  once the nose is up 10 deg or more, for the longest footprint over the nosing."""
  q = np.zeros((st.n_states, spec.N_ACTIONS), np.float32)
  pitch_feature = len(st.rangefinders) + 1
  for idx, digits in enumerate(itertools.product(*[range(r) for r in st.radices])):
    nose_up = digits[pitch_feature] >= 5
    q[idx, spec.action_of(0.0, 0.0) if nose_up else spec.action_of(40.0, 0.0)] = 1.0
  return q


def test_hand_made_table_climbs_the_single_step_where_fixed_fails():
  table = (rule_table(), spec.TINY)
  auto = paper.run_cell("single-step", "climb", "auto", 0, table)
  fixed = paper.run_cell("single-step", "climb", "fixed", 0)
  assert auto["success"] and not auto["tipped"] and auto["decisions"] >= 3
  assert not fixed["success"]
  assert auto["E"] > 0 and auto["V"] >= 0


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory):
  out = tmp_path_factory.mktemp("runs") / "run"
  res = subprocess.run([sys.executable, "-m", "mjx_flipper.train", "--state-spec", "tiny",
                        "--backend", "cpu", "--num-envs", "2", "--steps", "10", "--no-progress",
                        "--out", str(out)], capture_output=True, text=True, timeout=300)
  assert res.returncode == 0, res.stderr
  return out


def _eval(*args):
  return subprocess.run([sys.executable, "-m", "mjx_flipper.eval", *args],
                        capture_output=True, text=True, timeout=600)


@pytest.mark.slow
def test_cli_writes_every_output_and_reproduces(trained_run, tmp_path):
  outs = []
  for k in range(2):
    out = tmp_path / f"eval{k}"
    res = _eval("--checkpoint", str(trained_run), "--envs", "single-step",
                "--directions", "climb", "--out", str(out))
    assert res.returncode == 0, res.stderr
    outs.append(out)
  names = ["table2.md", "table2.csv", "table2.json", "table3.md", "table3.csv", "table3.json",
           "angular_velocity.csv", "runs.json", "fig21_angular_velocity.png",
           "fig22_distribution.png"]
  for n in names:
    assert (outs[0] / n).is_file(), n
  t2 = json.loads((outs[0] / "table2.json").read_text())
  assert t2[0]["fixed"] == "failed"
  for n in ("table2.md", "table3.md"):
    assert (outs[0] / n).read_text() == (outs[1] / n).read_text()


@pytest.mark.parametrize("args, message", [
    (["--checkpoint", "{tmp}/no-such-run", "--envs", "single-step"], "no such checkpoint"),
    (["--envs", "moon"], "unknown"),
    (["--envs", "lidar", "--policies", "fixed", "--cloud", "{tmp}/no-such.ply"], "no such file"),
    (["--envs", "heldout", "--heldout-seed", "-1"], "seed must be"),
    (["--envs", "single-step,single-step"], "single-step named twice"),
    (["--envs", "heldout", "--heldout-families", "kerbs,steps,kerbs"], "kerbs named twice"),
])
def test_bad_input_gives_one_line_and_exit_2(args, message, tmp_path, run_main):
  rc, _, err = run_main(eval_lib.main, *(a.format(tmp=tmp_path) for a in args),
                        "--out", tmp_path / "e")
  lines = [line for line in err.splitlines() if line.strip() and "warp" not in line]
  assert rc == 2 and len(lines) == 1 and message in lines[0], err


def test_corrupt_checkpoint_is_refused(tmp_path, run_main):
  run = tmp_path / "run"
  run.mkdir()
  (run / "config.json").write_text("{not json")
  rc, _, err = run_main(eval_lib.main, "--checkpoint", run, "--envs", "single-step",
                        "--out", tmp_path / "e")
  assert rc == 2 and "corrupt config" in err, err
  assert (run / "config.json").read_text() == "{not json"


def test_two_evals_into_one_out_dir_are_refused(tmp_path, run_main):
  from mjx_flipper.io import outdir
  out = tmp_path / "e"
  out.mkdir()
  fd = outdir.lock(out, "eval")  # Another eval process holds it.
  try:
    rc, _, err = run_main(eval_lib.main, "--policies", "fixed", "--envs", "single-step",
                          "--directions", "climb", "--out", out)
  finally:
    os.close(fd)
  assert rc == 2 and "another eval process" in err, err
  assert sorted(p.name for p in out.iterdir()) == []


def test_a_directory_where_a_result_goes_is_refused_before_the_runs(tmp_path, run_main):
  from mjx_flipper.io import outdir
  (tmp_path / "e" / "table2.md").mkdir(parents=True)
  (tmp_path / "e" / outdir.MARKER).write_text("eval\n")  # An earlier eval's --out.
  rc, out, err = run_main(eval_lib.main, "--policies", "fixed", "--envs", "single-step",
                          "--directions", "climb", "--overwrite", "--out", tmp_path / "e")
  assert rc == 2 and "table2.md is not a regular file" in err, err
  assert "Table II" not in out  # Refused up front, not after the evaluation.


def _mjx_decisions(q, stair: stairs.Stair, max_ticks=200):
  cfg = task.EnvConfig(state=spec.TINY, schedule="climb", learn=False, greedy=True)
  backend = mjx_backend.MjxBackend(cfg, 1)
  first = randomize.stairs_of([stair])
  carry = backend.init(jax.random.PRNGKey(0), first)
  table = jax.device_put(jnp.asarray(q), jax.devices()[0])
  carry = carry._replace(train=train_tick.with_table(backend.agent, carry.train, table))
  actions = []
  for _ in range(max_ticks):
    carry, ep = backend.run(carry, 1)
    if bool(ep.done[0, 0]):
      return actions, bool(ep.success[0, 0])
    if float(carry.env.since_decision[0]) == 0.0:  # It decided this tick.
      actions.append(int(carry.env.action[0]))
  return actions, False


@pytest.mark.slow
def test_mjx_and_c_mujoco_take_the_same_decisions_on_a_step_that_changes_them():
  q = rule_table()
  # A 0.22 m step: the table's action changes on it (40/0 level, 0/0 nose up, 40/0 on top),
  # and the pitch at each decision (C: about 0, 0, 16, 25, 0, 0 deg) is 5 deg or more from
  # the rule's 10 deg bin edge, so both simulators must see the same states to agree.
  stair = stairs.stairs(1, 0.22, 0.5)
  mjx_actions, mjx_success = _mjx_decisions(q, stair)
  cs = sim.CpuSim(stair)
  ctl = policy.table_controller(q, spec.TINY)
  cs.run(ctl, 40.0, stop=cs.reached_goal)
  c_actions = [a for _, _, a in ctl.decisions]
  assert mjx_success and cs.reached_goal(cs.measurement())
  assert len(set(c_actions)) >= 2, c_actions  # The table's choice changed along the way.
  # The final decision of the learner closes the episode; compare the decisions before it.
  assert mjx_actions[: len(c_actions)] == c_actions[: len(mjx_actions)]
  assert abs(len(mjx_actions) - len(c_actions)) <= 1


@pytest.mark.parametrize("args", [
    ("--checkpoint", "{tmp}/no-such-run", "--envs", "single-step"),
    ("--checkpoint", "{tmp}/bad.npz", "--envs", "single-step"),
    ("--envs", "lidar", "--policies", "fixed", "--cloud", "{tmp}/empty.xyz"),
])
def test_a_refused_eval_leaves_no_out_dir_behind(tmp_path, run_main, args):
  (tmp_path / "bad.npz").write_bytes(b"not a zip")
  (tmp_path / "empty.xyz").write_text("")
  rc, _, err = run_main(eval_lib.main, *(a.format(tmp=tmp_path) for a in args),
                        "--out", tmp_path / "new" / "e")
  assert rc == 2, err
  assert not (tmp_path / "new").exists()


@pytest.mark.parametrize("command", ["eval", "export", "train"])
def test_an_empty_out_is_refused(command, run_main, tmp_path):
  import importlib
  main = importlib.import_module(f"mjx_flipper.{command}").main
  extra = ("--checkpoint", str(tmp_path)) if command == "export" else ()
  rc, _, err = run_main(main, *extra, "--out", "")
  assert rc == 2 and "current directory" in err, err


def test_a_full_disk_during_overwrite_keeps_the_earlier_result_set_whole(tmp_path, run_main,
                                                                       monkeypatch):
  import errno
  import hashlib
  out = tmp_path / "e"
  args = ("--policies", "fixed", "--envs", "single-step", "--directions", "climb", "--out", out)
  rc, _, err = run_main(eval_lib.main, *args)
  assert rc == 0, err
  digest = lambda: {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in out.iterdir()}
  before = digest()
  assert set(paper.TABLE_FILES) <= set(before)

  def full(*_):  # The disk fills after the tables are written, at the figures.
    raise OSError(errno.ENOSPC, "No space left on device")

  monkeypatch.setattr(paper, "plot", full)
  rc, _, err = run_main(eval_lib.main, *args, "--overwrite")
  assert rc == 2 and "space" in err, err
  assert digest() == before  # Not 4 files of the new run and 4 of the old.


@pytest.mark.parametrize("place", ["run dir", "user dir", "dangling link"])
def test_eval_writes_only_into_a_new_or_empty_dir_or_an_earlier_evals(tmp_path, run_main, place):
  out = tmp_path / "o"
  if place == "dangling link":
    out.symlink_to(tmp_path / "nowhere")
  else:
    out.mkdir()
    (out / ("config.json" if place == "run dir" else "notes.txt")).write_text("mine")
  before = sorted(p.name for p in tmp_path.rglob("*"))
  rc, _, err = run_main(eval_lib.main, "--policies", "fixed", "--envs", "single-step",
                        "--directions", "climb", "--out", out)
  assert rc == 2 and len(err.strip().splitlines()) == 1 and str(out) in err, err
  assert sorted(p.name for p in tmp_path.rglob("*")) == before
