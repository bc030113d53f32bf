"""The benchmark scripts: what they write, how they refuse bad input, their arithmetic."""

import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).parents[2] / "benchmarks"
sys.path.insert(0, str(BENCH))

import time_to_skill

from terrains import stairs


def _bench(script: str, *args: str) -> subprocess.CompletedProcess:
  env = {**os.environ, "JAX_COMPILATION_CACHE_DIR": str(BENCH.parent / ".jax_cache")}
  return subprocess.run([sys.executable, str(BENCH / script), *args], capture_output=True,
                        check=False, text=True, env=env, timeout=600)


@pytest.mark.slow
def test_throughput_writes_csv_png_and_a_dated_results_table(tmp_path):
  res = _bench("throughput.py", "--backend", "cpu", "--num-envs", "2", "4", "--ticks", "2",
               "--state-spec", "tiny", "--out", str(tmp_path), "--results",
               str(tmp_path / "R.md"))
  assert res.returncode == 0, res.stderr[-2000:]
  rows = list(csv.DictReader((tmp_path / "throughput.csv").open()))
  assert [int(r["num_envs"]) for r in rows] == [2, 4]
  assert all(r["backend"] == "cpu" and float(r["env_steps_per_s"]) > 0 and r["mujoco"]
             for r in rows)
  assert (tmp_path / "throughput.png").stat().st_size > 0
  table = (tmp_path / "R.md").read_text()
  assert "throughput (cpu, tiny spec)" in table and "mujoco 3." in table
  assert "| cpu | c | 4 |" in table


@pytest.mark.slow
@pytest.mark.parametrize("args", [("--num-envs", "0"), ("--state-spec", "huge")])
def test_throughput_refuses_bad_flags_in_one_line(args, tmp_path):
  res = _bench("throughput.py", "--backend", "cpu", *args, "--out", str(tmp_path))
  assert res.returncode == 2
  assert "error: argument" in res.stderr.strip().splitlines()[-1]
  assert not (tmp_path / "throughput.csv").exists()


def test_a_rows_peak_memory_is_reported_only_where_it_is_the_rows_own():
  import throughput
  mib = 2**20
  # A row that raised the process's peak (3 GiB -> 4 GiB) owns it; one that ran below an
  # earlier row's 4 GiB peak has only what it holds.
  assert throughput.memory_columns(3 * 1024 * mib, {"peak_bytes_in_use": 4096 * mib,
                                                    "bytes_in_use": 2048 * mib}) == \
      {"live_mem_mib": 2048, "peak_mem_mib": 4096}
  assert throughput.memory_columns(4096 * mib, {"peak_bytes_in_use": 4096 * mib,
                                                "bytes_in_use": 300 * mib}) == \
      {"live_mem_mib": 300, "peak_mem_mib": None}
  assert throughput.memory_columns(0, {}) == {}  # XLA CPU keeps no statistics.


def test_solver_outcomes_steps_with_the_solver_it_is_asked_for(monkeypatch):
  import mujoco
  import numpy as np
  import solver_outcomes

  from mjx_flipper.core import robot
  from mjx_flipper.physics import sim
  used = []

  def run(self, controller, duration, **kw):
    used.append((self.model.opt.solver, self.model.opt.jacobian, self.model.opt.iterations))
    zero = np.zeros(1)
    return sim.Trace(t=zero, pos=np.zeros((1, 3)), roll=zero, pitch=zero, yaw=zero)

  monkeypatch.setattr(sim.CpuSim, "run", run)
  stair, pose = solver_outcomes.forty_pairs()[0]
  rc = robot.RobotConfig(solver_iterations=7, ls_iterations=7)
  for name, jacobian in (("cg", "auto"), ("newton", "sparse")):
    solver_outcomes.outcome(stair, pose, rc, name, jacobian)
  solver, jac = mujoco.mjtSolver, mujoco.mjtJacobian
  assert used == [(solver.mjSOL_CG, jac.mjJAC_AUTO, 7),
                  (solver.mjSOL_NEWTON, jac.mjJAC_SPARSE, 7)]


def test_steady_rate_is_episodes_between_first_and_last_evaluation():
  rows = [{"train_s": 63.8, "episodes": 7254}, {"train_s": 120.2, "episodes": 18975},
          {"train_s": 240.9, "episodes": 45974}]
  # 1000 * (240.9 - 63.8) / (45974 - 7254) = 4.574 s per 1000 episodes.
  assert time_to_skill.steady_s_per_1000(rows) == 4.6
  assert time_to_skill.steady_s_per_1000(rows[:1]) == "-"


def test_the_climbable_subset_is_computed_once_per_suite_and_cached(tmp_path, monkeypatch):
  import numpy as np
  calls = []
  monkeypatch.setattr(time_to_skill.heldout, "climbable",
                      lambda rows: calls.append(len(rows)) or np.arange(len(rows)) % 2 == 0)
  cache = tmp_path / "climbable.npy"
  first = time_to_skill._climbable([0, 1, 2], cache)
  again = time_to_skill._climbable([0, 1, 2], cache)  # A second variant on the same suite.
  assert calls == [3] and first.tolist() == again.tolist() == [True, False, True]
  with pytest.raises(SystemExit, match="holds 3 stairs, this suite 5"):  # Not overwritten.
    time_to_skill._climbable([0, 1, 2, 3, 4], cache)
  assert calls == [3] and np.load(cache).shape == (3,)
  notes = tmp_path / "notes.txt"
  notes.write_text("mine")
  with pytest.raises(SystemExit, match="not a climbable cache"):
    time_to_skill._climbable([0, 1, 2], notes)
  assert notes.read_text() == "mine"


def test_contact_budget_counts_a_worlds_contacts_under_the_warp_caps(tmp_path):
  from mjx_flipper.physics import mjx_worlds
  results = tmp_path / "R.md"
  res = _bench("contact_budget.py", "--per-cell", "1", "--families", "random", "--poses",
               "0/0", "--results", str(results))
  assert res.returncode == 0, res.stderr
  rows = [line.split("|") for line in results.read_text().splitlines()
          if line.startswith("| random") or line.startswith("| all")]
  assert len(rows) == 2
  episodes, most, rows_most = int(rows[1][2]), int(rows[1][3]), int(rows[1][6])
  assert episodes == 2  # One climb and one descent, one pose.
  # Standing on its tracks a world holds several contacts; none nears the caps.
  assert 4 <= most < mjx_worlds.NACON_PER_WORLD and 4 * most <= rows_most < mjx_worlds.NJMAX


def test_iterations_row_summarises_each_worlds_and_the_slowest_worlds_iterations():
  """Hand-computed: 2 ticks x 2 worlds, cap 10."""
  import types

  import numpy as np
  import profile_step
  model = types.SimpleNamespace(opt=types.SimpleNamespace(iterations=10, tolerance=1e-4))
  row = profile_step.iterations_row("solver tolerance 1e-4", "warp", model,
                                    np.array([[1, 3], [2, 10]]))
  assert (row["num_envs"], row["ticks"], row["cap"], row["mean"], row["max"]) == (2, 2, 10, 4.0, 10)
  assert (row["variant"], row["tolerance"]) == ("solver tolerance 1e-4", 1e-4)
  assert row["slowest_world_median"] == 6.5  # The median of 3 and 10.
  assert row["steps_with_a_world_at_cap_pct"] == 50.0


@pytest.mark.slow
def test_solver_iterations_count_each_worlds_solve_up_to_its_cap():
  """Robots at a step's foot swinging their flippers to 40 deg: each world's solve takes at
  least one iteration and at most the model's cap, 10, where one step takes more than 2; with
  the cap at 2, no step takes more."""
  pytest.importorskip("warp")
  import copy

  import jax.numpy as jnp
  import profile_step

  from mjx_flipper.core import randomize, task
  from mjx_flipper.physics import mjx_worlds
  worlds = mjx_worlds.Worlds(task.EnvConfig(), 2, impl="warp")
  stair = randomize.stairs_of([stairs.stairs(1, 0.15, 0.3)] * 2)
  geom_pos, ctrl = worlds.geom_pos(stair), worlds.flipper_ctrl(jnp.full(2, 40.0), jnp.zeros(2))
  free = profile_step.solver_iterations(worlds, geom_pos, ctrl, worlds.fresh_data(stair), 4)
  capped_model = copy.copy(worlds.model)
  capped_model.opt.iterations = 2
  worlds.mx = worlds.put(capped_model)
  capped = profile_step.solver_iterations(worlds, geom_pos, ctrl, worlds.fresh_data(stair), 4)
  assert free.shape == capped.shape == (4, 2)
  assert free.min() >= 1 and 2 < free.max() <= 10, free  # Some step needs more than 2.
  assert capped.min() >= 1 and capped.max() <= 2, capped


@pytest.mark.slow
def test_policy_speed_reports_simulated_over_wall_time_of_a_policy_file(tmp_path):
  import numpy as np

  from mjx_flipper import export
  from mjx_flipper.core import spec, task
  from mjx_flipper.training import checkpoint, policy_files
  run, npz = tmp_path / "run", tmp_path / "p.npz"
  q = np.zeros((spec.TINY.n_states, spec.N_ACTIONS), np.float32)
  q[:, spec.action_of(20.0, 0.0)] = 1.0
  policy_files.save_table(run, q, task.EnvConfig(state=spec.TINY))
  assert export.main(["--checkpoint", str(run), "--out", str(npz)]) == 0
  res = _bench("policy_speed.py", str(npz), "--episodes", "1", "--env", "single-step",
               "--results", str(tmp_path / "R.md"))
  assert res.returncode == 0, res.stderr[-2000:]
  assert "episode 0:" in res.stdout
  table = (tmp_path / "R.md").read_text()
  assert "Deployed policy in C MuJoCo, one core" in table and "| table | single-step | 1 |" in table
  bad = _bench("policy_speed.py", str(tmp_path / "missing.npz"))
  assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1


def test_the_hostile_input_battery_tells_handled_from_mishandled(tmp_path):
  import hostile_inputs as hi
  base = tmp_path / "base"
  base.mkdir()
  (base / "data.txt").write_text("the user's")
  py = [sys.executable, "-c"]
  verdict = lambda argv, expect="refuse": hi.run_case(
      hi.Case("c", [*py, argv], None, expect, {}, 30), base, tmp_path / "c")
  assert verdict("import sys; print('error: bad', file=sys.stderr); sys.exit(2)")["handled"]
  assert verdict("raise ValueError('x')")["why"] == "traceback"
  assert verdict("pass")["why"] == "exit 0"  # Bad input accepted.
  assert verdict("pass", "any")["handled"]  # ... where accepting it is right.
  assert verdict("open('data.txt', 'w').write('gone'); raise SystemExit(2)")["why"] == \
      "changed data.txt"
  assert verdict("import sys; [print(k, file=sys.stderr) for k in range(3)]; sys.exit(2)")[
      "why"] == "3 lines"
  assert (base / "data.txt").read_text() == "the user's"  # Each case runs on a copy.


@pytest.mark.slow
def test_the_hostile_input_battery_runs_a_selection(tmp_path):
  res = _bench("hostile_inputs.py", "--out", str(tmp_path / "o"), "--only", "export --member '")
  assert res.returncode == 0, res.stderr[-2000:]
  rows = list(csv.DictReader((tmp_path / "o" / "cases.csv").open()))
  assert len(rows) == 5 and all(r["handled"] == "True" for r in rows), rows
  assert "handled 5 of 5" in res.stdout
