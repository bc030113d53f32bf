"""Policy export: the visited rows of a table, kilobytes, usable wherever a run is."""

import subprocess
import sys

import numpy as np
import pytest

from mjx_flipper.core import spec, task
from mjx_flipper.evaluation import paper
from mjx_flipper.training import checkpoint, policy_files

pytestmark = pytest.mark.slow  # Every test here starts CLIs or long MJX runs.



def test_export_keeps_the_visited_rows_and_evaluates_the_same(tmp_path):
  q = np.zeros((spec.TINY.n_states, spec.N_ACTIONS), np.float32)
  visited = [5, 77, 1200]
  for s in visited:
    q[s, spec.action_of(20.0, 0.0)] = 1.0 + s
  run = tmp_path / "run"
  policy_files.save_table(run, q, task.EnvConfig(state=spec.TINY))
  out = tmp_path / "policy.npz"
  res = subprocess.run([sys.executable, "-m", "mjx_flipper.export", "--checkpoint", str(run),
                        "--out", str(out)], capture_output=True, text=True, timeout=300)
  assert res.returncode == 0, res.stderr
  assert "3 visited states" in res.stdout
  assert out.stat().st_size < 10_000
  table, st = policy_files.load_table(out)
  assert st == spec.TINY and table.shape == q.shape
  for s in (0, 5, 77, 1200, 1295):
    np.testing.assert_array_equal(table[s], q[s])
  a = paper.run_cell("single-step", "climb", "auto", 0, (q, spec.TINY))
  b = paper.run_cell("single-step", "climb", "auto", 0, policy_files.load_table(out))
  assert a["success"] == b["success"] and a["decisions"] == b["decisions"]
  # A second export to the same file is refused, and the file is kept.
  before = out.read_bytes()
  res = subprocess.run([sys.executable, "-m", "mjx_flipper.export", "--checkpoint", str(run),
                        "--out", str(out)], capture_output=True, text=True, timeout=300)
  assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1
  assert out.read_bytes() == before


def test_a_malformed_policy_file_gets_one_line(tmp_path):
  bad = tmp_path / "bad.npz"
  bad.write_bytes(b"not a zip")
  res = subprocess.run([sys.executable, "-m", "mjx_flipper.eval", "--checkpoint", str(bad),
                        "--envs", "single-step", "--out", str(tmp_path / "e")],
                       capture_output=True, text=True, timeout=300)
  assert res.returncode == 2 and "not a policy file" in res.stderr
  assert len(res.stderr.strip().splitlines()) == 1
