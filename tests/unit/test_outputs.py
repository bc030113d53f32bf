"""Files written whole, under a name of their own, never over a user's file: the one way
results are written (`outdir.atomic`), and export's use of it."""

import hashlib
import os

import jax.numpy as jnp
import numpy as np
import pytest

from mjx_flipper import export
from mjx_flipper.core import spec, task
from mjx_flipper.io import outdir
from mjx_flipper.training import checkpoint, policy_files, run_config, train_tick


def _digest(path):
  return hashlib.sha256(path.read_bytes()).hexdigest()


def test_the_temporary_never_takes_a_users_file(tmp_path):
  target = tmp_path / "p.npz"
  users = tmp_path / ".p.partial.npz"  # The name a fixed temporary would have had.
  users.write_bytes(b"the user's notes")
  with outdir.atomic(target) as tmp:
    assert tmp != users and tmp.parent == tmp_path and tmp.suffix == ".npz"
    tmp.write_bytes(b"result")
  assert target.read_bytes() == b"result" and users.read_bytes() == b"the user's notes"
  assert sorted(p.name for p in tmp_path.iterdir()) == [".p.partial.npz", "p.npz"]


def test_an_exclusive_write_never_replaces_what_appeared_meanwhile(tmp_path):
  target = tmp_path / "p.npz"
  with pytest.raises(FileExistsError), outdir.atomic(target, exclusive=True) as tmp:
    tmp.write_bytes(b"mine")
    target.write_bytes(b"the other writer's")  # Another export finished first.
  assert target.read_bytes() == b"the other writer's"
  assert sorted(p.name for p in tmp_path.iterdir()) == ["p.npz"]


def _two_checkpoints(run):
  """A run dir whose checkpoint 0 holds 20/0 in state 5 and checkpoint 7 holds 0/0 there."""
  cfg = task.EnvConfig(state=spec.TINY)
  q = np.zeros((spec.TINY.n_states, spec.N_ACTIONS), np.float32)
  q[5, spec.action_of(20.0, 0.0)] = 1.0
  policy_files.save_table(run, q, cfg)
  train, env, physics, _ = checkpoint.restore(run)
  q[5] = 0.0
  q[5, spec.action_of(0.0, 0.0)] = 1.0
  train = train_tick.with_table(run_config.agent_from(run_config.read_config(run)), train,
                                jnp.asarray(q))
  # Saved at tick 7, as a run would: a checkpoint's name is its tick.
  train = train._replace(counters=train.counters._replace(
      ticks=jnp.asarray(7, train.counters.ticks.dtype)))
  mgr = checkpoint.manager(run)
  checkpoint.save(mgr, 7, train, env, physics)
  mgr.close()


def test_export_of_a_named_checkpoint_exports_that_one(tmp_path):
  run = tmp_path / "run"
  _two_checkpoints(run)
  for step, pose in ((0, (20.0, 0.0)), (7, (0.0, 0.0))):
    out = tmp_path / f"p{step}.npz"
    assert export.main(["--checkpoint", str(run / "checkpoints" / str(step)),
                        "--out", str(out)]) == 0
    q, _ = policy_files.load_table(out)
    assert int(np.argmax(q[5])) == spec.action_of(*pose)
  newest, _ = policy_files.load_q_table(run)  # The run itself: its newest, checkpoint 7.
  assert int(np.argmax(newest[5])) == spec.action_of(0.0, 0.0)


def test_export_refuses_an_out_that_is_a_link_or_a_file(tmp_path, capsys):
  run = tmp_path / "run"
  _two_checkpoints(run)
  elsewhere = tmp_path / "elsewhere.npz"
  link = tmp_path / "link.npz"
  os.symlink(elsewhere, link)  # Dangling: its target does not exist yet.
  assert export.main(["--checkpoint", str(run), "--out", str(link)]) == 2
  assert "exists" in capsys.readouterr().err
  assert link.is_symlink() and not elsewhere.exists()
  kept = tmp_path / "kept.npz"
  kept.write_bytes(b"a user's file")
  before = _digest(kept)
  assert export.main(["--checkpoint", str(run), "--out", str(kept)]) == 2
  assert _digest(kept) == before


def test_a_table_policy_refuses_a_state_outside_its_table(tmp_path):
  from mjx_flipper.envs.gym import LearnedPolicy
  run = tmp_path / "run"
  _two_checkpoints(run)
  out = tmp_path / "p.npz"
  assert export.main(["--checkpoint", str(run), "--out", str(out)]) == 0
  for source in (run, out):  # A run directory (dense) and a policy file (sparse) alike.
    policy = LearnedPolicy(source)
    assert policy({"state": 5}) == spec.action_of(0.0, 0.0)
    for state in (-1, spec.TINY.n_states, 10**9):
      with pytest.raises(ValueError, match="outside the table"):
        policy({"state": state})


def test_a_policy_file_with_a_state_twice_is_refused(tmp_path):
  run = tmp_path / "run"
  _two_checkpoints(run)
  good = tmp_path / "p.npz"
  assert export.main(["--checkpoint", str(run), "--out", str(good)]) == 0
  with np.load(good) as z:
    parts = dict(z)
  parts["states"] = np.array([5, 5])
  parts["rows"] = np.stack([parts["rows"][0], -parts["rows"][0]])
  twice = tmp_path / "twice.npz"
  np.savez(twice, **parts)
  with pytest.raises(checkpoint.CheckpointError, match="twice"):
    policy_files.load_table(twice)


def test_a_policy_file_named_in_capitals_is_a_policy_file(tmp_path):
  run = tmp_path / "run"
  _two_checkpoints(run)
  out = tmp_path / "POLICY.NPZ"
  assert export.main(["--checkpoint", str(run), "--out", str(out)]) == 0
  q, st = policy_files.load_table(out)
  assert st == spec.TINY and int(np.argmax(q[5])) == spec.action_of(0.0, 0.0)


def test_two_commands_claiming_one_out_at_once_are_refused(tmp_path):
  import subprocess
  import sys
  out = tmp_path / "o"
  # A script as the experiments are: its refusal is one line and exit 2 (`errors.run`).
  hold = ("import pathlib, sys, time\nfrom mjx_flipper.io import errors, outdir\n"
          "def main():\n"
          "  outdir.claim(pathlib.Path(sys.argv[1]), 'experiments/x')\n"
          "  print('held', flush=True)\n  time.sleep(30)\n"
          "errors.run(main)\n")
  first = subprocess.Popen([sys.executable, "-c", hold, str(out)], stdout=subprocess.PIPE,
                           text=True)
  try:
    assert first.stdout.readline().strip() == "held"
    second = subprocess.run([sys.executable, "-c", hold, str(out)], capture_output=True,
                            text=True, timeout=60)
    assert second.returncode == 2 and "another x process" in second.stderr, second.stderr
  finally:
    first.kill()
    first.wait()


def test_a_file_written_whole_has_the_mode_open_would_give(tmp_path):
  from mjx_flipper.io import outdir
  umask = os.umask(0o022)
  try:
    outdir.write_atomic(tmp_path / "r.md", "x")
  finally:
    os.umask(umask)
  assert (tmp_path / "r.md").stat().st_mode & 0o777 == 0o644
