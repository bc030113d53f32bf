"""Bad or hostile input: one line, exit 2, and nothing the user had is touched.

Each case hashes what was in its directory before the command and checks it after.
"""

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mjx_flipper.io import outdir
from terrains import cloud_io, scan

pytestmark = pytest.mark.slow  # Every test here starts CLIs or long MJX runs.

ROOT = Path(__file__).resolve().parents[2]
TRAIN = ("--backend", "cpu", "--num-envs", "2", "--steps", "10", "--state-spec", "tiny",
         "--no-progress")


# The child caps its own address space, then runs the module as `-m` would: a preexec_fn would
# run Python between fork and exec in this multithreaded (JAX) process, which can deadlock.
_CAPPED = ("import resource, runpy, sys; cap = int(sys.argv.pop(1)); "
           "resource.setrlimit(resource.RLIMIT_AS, (cap, cap)); "
           "runpy.run_module(sys.argv.pop(1), run_name='__main__', alter_sys=True)")


def _run(module_or_script, *args, cwd=ROOT, limit_bytes=None, timeout=600):
  if module_or_script.endswith(".py"):
    assert not limit_bytes, "a memory cap is for modules"
    cmd = [sys.executable, str(ROOT / module_or_script)]
  elif limit_bytes:
    cmd = [sys.executable, "-c", _CAPPED, str(limit_bytes), module_or_script]
  else:
    cmd = [sys.executable, "-m", module_or_script]
  env = dict(os.environ, PYTHONPATH=str(ROOT))
  return subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=timeout, cwd=cwd,
                        env=env)


def _snapshot(root: Path) -> dict:
  """Relative path -> sha256 of every file under root (and the set of dirs)."""
  out = {}
  for p in sorted(root.rglob("*")):
    rel = str(p.relative_to(root))
    out[rel] = hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir"
  return out


def _refused(res, *words):
  """Exit 2 with exactly one line on stderr, which names `words`."""
  lines = res.stderr.strip().splitlines()
  assert res.returncode == 2, res.stderr[-1500:]
  assert len(lines) == 1, res.stderr[-1500:]
  for w in words:
    assert w in lines[0], lines[0]


@pytest.fixture
def notes(tmp_path):
  d = tmp_path / "notes"
  d.mkdir()
  (d / "thesis.md").write_text("three years of work\n")
  (d / "run").mkdir()
  (d / "run" / "episodes.csv").write_text("episode\n1\n")
  return d


# -- terrains.lidar ----------------------------------------------------------------------------
def test_lidar_refuses_a_dir_that_holds_other_files(notes):
  before = _snapshot(notes.parent)
  _refused(_run("terrains.lidar", "--out", str(notes)), "other files")
  _refused(_run("terrains.lidar", "--out", str(notes), "--overwrite"), "other files")
  _refused(_run("terrains.lidar", "--out", ".", cwd=notes), "other files")
  assert _snapshot(notes.parent) == before


def test_lidar_replaces_its_own_output_only_with_overwrite(tmp_path):
  out = tmp_path / "terrain"
  assert _run("terrains.lidar", "--out", str(out)).returncode == 0
  assert (out.stat().st_mode & 0o777) != 0o700  # A normal dir, not mkdtemp's private one.
  before = _snapshot(tmp_path)
  _refused(_run("terrains.lidar", "--out", str(out)), "--overwrite")
  assert _snapshot(tmp_path) == before
  assert _run("terrains.lidar", "--out", str(out), "--overwrite").returncode == 0
  assert sorted(p.name for p in tmp_path.iterdir()) == ["terrain"]  # No temp dirs left.
  (out / "my_notes.txt").write_text("mine")  # Now it is not only ours: refused.
  _refused(_run("terrains.lidar", "--out", str(out), "--overwrite"), "other files")
  assert (out / "my_notes.txt").read_text() == "mine"


def test_lidar_refuses_a_nan_translation(tmp_path):
  _refused(_run("terrains.lidar", "--out", str(tmp_path / "t"), "--translate", "nan", "0", "0"),
           "finite")
  assert not (tmp_path / "t").exists()


@pytest.fixture(scope="module")
def scanned_points():
  return scan.simulate_scan()


def test_stray_points_and_duplicates_fit_in_a_small_memory(tmp_path, scanned_points):
  pts = np.concatenate([scanned_points, [[1e7, 0.0, 0.0], [0.0, 0.0, 1e4], [1000.0, 0.2, 0.0]],
                        np.zeros((20_000, 3))])
  cloud_io.write(tmp_path / "c.npy", pts)
  res = _run("terrains.lidar", "--cloud", str(tmp_path / "c.npy"), "--out", str(tmp_path / "t"),
             limit_bytes=3 * 2**30)
  assert res.returncode == 0, res.stderr[-1500:]
  assert "7 steps" in res.stdout
  grid = np.load(tmp_path / "t" / "hfield.npy")
  assert grid.size < 2_000_000  # Sized by the stair, not by the stray point 10,000 km away.


def test_a_cloud_of_far_or_identical_points_gets_one_line(tmp_path):
  cloud_io.write(tmp_path / "far.npy", np.array([[1e7, 0, 0], [2e7, 0, 0], [3e7, 1, 1.0]] * 50))
  cloud_io.write(tmp_path / "same.npy", np.zeros((20_000, 3)))
  for name in ("far.npy", "same.npy"):
    res = _run("terrains.lidar", "--cloud", str(tmp_path / name), "--out", str(tmp_path / "t"),
               limit_bytes=3 * 2**30)
    _refused(res, "points")
  assert not (tmp_path / "t").exists()


# -- train -------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
  out = tmp_path_factory.mktemp("train") / "run"
  res = _run("mjx_flipper.train", *TRAIN, "--out", str(out))
  assert res.returncode == 0, res.stderr[-1500:]
  return out


def test_train_refuses_an_out_dir_with_anything_in_it(notes, run_dir):
  before = _snapshot(notes.parent)
  _refused(_run("mjx_flipper.train", *TRAIN, "--out", str(notes)), "already holds")
  assert _snapshot(notes.parent) == before
  before = _snapshot(run_dir)
  _refused(_run("mjx_flipper.train", *TRAIN, "--out", str(run_dir)), "--resume")
  assert _snapshot(run_dir) == before


def test_two_runs_in_the_same_second_get_their_own_dirs(tmp_path, monkeypatch):
  from mjx_flipper.training import runs
  monkeypatch.chdir(tmp_path)
  a, b = runs.new_run_dir(None), runs.new_run_dir(None)
  assert a[0] != b[0] and a[0].is_dir() and b[0].is_dir()


def test_a_run_dir_in_use_is_refused(run_dir):
  from mjx_flipper.io import outdir
  lock = outdir.lock(run_dir, "train")  # Another process holding it, as flock sees it.
  try:
    before = _snapshot(run_dir)
    _refused(_run("mjx_flipper.train", "--resume", str(run_dir), "--no-progress"), "another")
    assert _snapshot(run_dir) == before
  finally:
    os.close(lock)


@pytest.mark.parametrize("flag", [("--state-spec", "paper"), ("--terrain", "single-step"),
                                  ("--schedule", "mixed"), ("--seed", "5"), ("--num-envs", "4"),
                                  ("--backend", "mjx"), ("--out", "elsewhere"),
                                  ("--epsilon", "0.1"), ("--goal-bonus", "5"),
                                  ("--agent", "anneal"),
                                  # Flags that would do nothing on this cpu run.
                                  ("--physics-impl", "jax"), ("--devices", "2")])
def test_resume_refuses_a_changed_configuration_naming_it(run_dir, flag):
  before = _snapshot(run_dir)
  res = _run("mjx_flipper.train", "--resume", str(run_dir), *flag, "--no-progress")
  _refused(res, flag[0].lstrip("-").split("-")[0])
  assert _snapshot(run_dir) == before


@pytest.mark.parametrize("args, words", [
    (("--epsilon", "1.5"), ("--epsilon",)), (("--temperature", "0"), ("--temperature",)),
    (("--alpha-end", "0.01"), ("--anneal-episodes",)), (("--goal-bonus", "inf"), ("--goal",)),
    (("--duplicates", "sum"), ("--duplicates",))])
def test_train_refuses_bad_variant_flags_in_one_line(tmp_path, args, words):
  _refused(_run("mjx_flipper.train", *TRAIN, "--out", str(tmp_path / "r"), *args), *words)
  assert not (tmp_path / "r").exists()


def test_config_holds_everything_to_rebuild_the_run(run_dir):
  import json
  cfg = json.loads((run_dir / "config.json").read_text())
  for key in ("env", "backend", "num_envs", "seed", "physics_impl", "devices", "state_spec",
              "episodes", "steps", "checkpoint_every", "threads", "init_from", "transfer_rate"):
    assert key in cfg, key
  assert cfg["state_spec"] == "tiny" and cfg["steps"] == 10


@pytest.mark.parametrize("content", [b"\x89\xff\xfe random bytes", b"{}", b'{"env": {}}',
                                     b'{"env": {"nonsense": 1}}'])
@pytest.mark.parametrize("cli", ["train", "eval", "drive"])
def test_a_damaged_config_gets_one_line_naming_it(tmp_path, run_dir, content, cli):
  import shutil
  broken = tmp_path / "broken"
  shutil.copytree(run_dir, broken)
  (broken / "config.json").write_bytes(content)
  before = _snapshot(broken)
  args = {"train": ("mjx_flipper.train", "--resume", str(broken), "--no-progress"),
          "eval": ("mjx_flipper.eval", "--checkpoint", str(broken), "--envs", "single-step",
                   "--out", str(tmp_path / "e")),
          "drive": ("mjx_flipper.drive", "--checkpoint", str(broken), "--script", "forward 1s")}
  _refused(_run(*args[cli]), "config.json")
  assert _snapshot(broken) == before


def test_a_run_killed_before_its_first_checkpoint_resumes_from_scratch(tmp_path, run_dir):
  import shutil
  killed = tmp_path / "killed"
  shutil.copytree(run_dir, killed)
  shutil.rmtree(killed / "checkpoints")
  (killed / "checkpoints").mkdir()
  (killed / "checkpoints" / "10.orbax-checkpoint-tmp-0").mkdir()  # A half-written save.
  res = _run("mjx_flipper.train", "--resume", str(killed), "--no-progress")
  assert res.returncode == 0, res.stderr[-1500:]
  assert "starting the run over" in res.stdout


def test_a_corrupt_checkpoint_gets_one_clean_line(tmp_path, run_dir):
  import shutil
  bad = tmp_path / "bad"
  shutil.copytree(run_dir, bad)
  for f in (bad / "checkpoints").rglob("*"):
    if f.is_file() and f.stat().st_size > 100:
      f.write_bytes(b"\0" * 64)
  for args in (("mjx_flipper.eval", "--checkpoint", str(bad), "--envs", "single-step",
                "--out", str(tmp_path / "e")),
               ("mjx_flipper.train", "--resume", str(bad), "--no-progress")):
    res = _run(*args)
    _refused(res, "unreadable")
    assert "Event loop is closed" not in res.stderr


def test_refused_commands_leave_nothing_behind(tmp_path):
  _refused(_run("mjx_flipper.train", *TRAIN, "--resume", str(tmp_path / "missing")),
           "no such run")
  assert not (tmp_path / "missing").exists()
  _refused(_run("mjx_flipper.train", *TRAIN, "--out", str(tmp_path / "a"), "--init-from",
                str(tmp_path / "missing")), "no such")
  assert not (tmp_path / "a").exists()
  _refused(_run("mjx_flipper.train", "--backend", "mjx", "--devices", "3", "--num-envs", "3",
                "--steps", "1", "--no-progress", "--out", str(tmp_path / "b")), "devices")
  assert not (tmp_path / "b").exists()
  _refused(_run("mjx_flipper.train", "--coordinator", "localhost:1", "--num-processes", "2",
                "--process-id", "5", "--out", str(tmp_path / "c")), "process-id")
  assert not (tmp_path / "c").exists()


def test_episodes_csv_is_lf_only_and_byte_identical_across_resume(tmp_path):
  a, b = tmp_path / "a", tmp_path / "b"
  base = ("--backend", "cpu", "--num-envs", "4", "--state-spec", "tiny", "--no-progress")
  assert _run("mjx_flipper.train", *base, "--steps", "160", "--out", str(a)).returncode == 0
  assert _run("mjx_flipper.train", *base, "--steps", "80", "--checkpoint-every", "1",
              "--out", str(b)).returncode == 0
  res = _run("mjx_flipper.train", "--resume", str(b), "--steps", "160", "--no-progress")
  assert res.returncode == 0, res.stderr[-1500:]
  assert "nan" not in res.stdout
  raw = (a / "episodes.csv").read_bytes()
  assert b"\r" not in raw and raw.count(b"\n") > 1
  assert (b / "episodes.csv").read_bytes() == raw


# -- eval and drive ----------------------------------------------------------------------------
def test_eval_checks_its_out_before_any_run(tmp_path, run_dir):
  f = tmp_path / "file"
  f.write_text("keep me")
  _refused(_run("mjx_flipper.eval", "--checkpoint", str(run_dir), "--out", str(f)),
           "not a directory")
  assert f.read_text() == "keep me"
  _refused(_run("mjx_flipper.eval", "--checkpoint", str(run_dir), "--envs", "single-step",
                "--cloud", str(f), "--out", str(tmp_path / "e")), "lidar")


def test_eval_never_replaces_an_earlier_result_unasked(tmp_path, run_dir):
  out = tmp_path / "e"
  out.mkdir()
  (out / outdir.MARKER).write_text("eval\n")  # An earlier eval's --out ...
  (out / "table2.md").write_text("an earlier result")
  (out / "notes.txt").write_text("mine")
  before = _snapshot(out)
  args = ("mjx_flipper.eval", "--checkpoint", str(run_dir), "--envs", "single-step",
          "--directions", "climb", "--policies", "fixed", "--out", str(out))
  _refused(_run(*args), "table2.md", "--overwrite")
  assert _snapshot(out) == before
  assert _run(*args, "--overwrite").returncode == 0
  assert (out / "table2.md").read_text() != "an earlier result"
  assert (out / "notes.txt").read_text() == "mine"  # Not its file: untouched.


@pytest.mark.parametrize("args, words", [
    (("--fps", "0"), ("--fps",)), (("--fps", "-5"), ("--fps",)),
    (("--script", "forward 1s", "--record", "x.txt"), ("mp4",)),
    (("--script", "forward 0s"), ("0.1 s",)),
    ((), ("--script",)),  # The viewer without a display.
])
def test_drive_refuses_bad_flags_in_one_line(tmp_path, args, words):
  env_display = os.environ.pop("DISPLAY", None)
  try:
    res = _run("mjx_flipper.drive", "--fixed", *args, cwd=tmp_path)
  finally:
    if env_display is not None:
      os.environ["DISPLAY"] = env_display
  _refused(res, *words)
  assert list(tmp_path.iterdir()) == []


def test_video_without_osmesa_gets_the_hint(tmp_path):
  code = ("import ctypes.util, sys; ctypes.util.find_library = lambda name: None; "
          "sys.argv = ['drive', '--fixed', '--script', 'forward 1s', '--record', 'v.mp4']; "
          "from mjx_flipper import drive; sys.exit(drive.main())")
  env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY")}
  env["PYTHONPATH"] = str(ROOT)
  res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path,
                       env=env, timeout=120)
  _refused(res, "libosmesa6", "MUJOCO_GL=egl")


# -- benchmarks and experiments ----------------------------------------------------------------
@pytest.mark.parametrize("script, args", [
    ("benchmarks/scaling.py", ("--devices", "0")),
    ("benchmarks/scaling.py", ("--devices", "2")),  # One CPU device here.
    ("benchmarks/time_to_skill.py", ("--budget-s", "-1")),
    ("experiments/scale_up.py", ("--scaled-envs", "0")),
    ("experiments/reproduce_paper.py", ("--seeds", "0")),
])
def test_scripts_refuse_bad_counts(tmp_path, script, args):
  res = _run(script, *args, cwd=tmp_path)
  assert res.returncode == 2, res.stderr[-1500:]
  assert "error" in res.stderr.strip().splitlines()[-1]
  assert list(tmp_path.iterdir()) == []


# -- no user file lost ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def checkpointed_run(tmp_path_factory):
  """A finished run of 200 ticks with a checkpoint after every episode (orbax keeps two).
  On drops (one step down, the goal some 6 s away) episodes end within every 50-tick chunk."""
  out = tmp_path_factory.mktemp("ckpt") / "run"
  res = _run("mjx_flipper.train", "--backend", "cpu", "--num-envs", "2", "--state-spec", "tiny",
             "--no-progress", "--steps", "200", "--terrain", "drops",
             "--checkpoint-every", "1", "--out", str(out))
  assert res.returncode == 0, res.stderr[-1500:]
  assert len([p for p in (out / "checkpoints").iterdir() if p.name.isdigit()]) == 2
  return out


def test_resume_without_checkpoints_refuses_and_keeps_the_history(tmp_path, checkpointed_run):
  import shutil
  run = tmp_path / "run"
  shutil.copytree(checkpointed_run, run)
  shutil.rmtree(run / "checkpoints")
  before = _snapshot(run)
  _refused(_run("mjx_flipper.train", "--resume", str(run), "--no-progress"),
           "no checkpoint left", "episodes.csv")
  assert _snapshot(run) == before


def test_a_damaged_newest_checkpoint_falls_back_to_the_older_one(tmp_path, checkpointed_run):
  import shutil
  run = tmp_path / "run"
  shutil.copytree(checkpointed_run, run)
  steps = sorted(int(p.name) for p in (run / "checkpoints").iterdir() if p.name.isdigit())
  newest = run / "checkpoints" / str(steps[-1])
  biggest = max((p for p in newest.rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)
  biggest.unlink()  # One data file of the newest checkpoint lost.
  res = _run("mjx_flipper.train", "--resume", str(run), "--no-progress")
  assert res.returncode == 0, res.stderr[-1500:]
  assert f"using checkpoint {steps[0]}" in res.stderr
  assert f"kept as checkpoints/{steps[-1]}.damaged" in res.stderr
  assert "Traceback" not in res.stderr and "Event loop is closed" not in res.stderr
  # The damaged checkpoint is kept, set aside; the redone one took its step.
  assert (run / "checkpoints" / f"{steps[-1]}.damaged").is_dir()
  assert (run / "checkpoints" / str(steps[-1])).is_dir()
  # Resumed from the older one, it redid the last ticks exactly: the same history.
  assert (run / "episodes.csv").read_bytes() == (checkpointed_run / "episodes.csv").read_bytes()


@pytest.mark.parametrize("script", ["experiments/reproduce_paper.py",
                                    "experiments/learning_study.py",
                                    "experiments/generalization_map.py",
                                    "experiments/scale_up.py", "benchmarks/throughput.py",
                                    "benchmarks/time_to_skill.py", "benchmarks/memory.py"])
def test_scripts_refuse_an_out_dir_of_a_users_files(notes, script):
  (notes / "table2.md").write_text("my own table\n")
  before = _snapshot(notes.parent)
  _refused(_run(script, "--out", str(notes)), "did not write")
  assert _snapshot(notes.parent) == before


def test_scripts_check_results_paths_before_measuring(tmp_path):
  """Refused before any work, and before the scripts that claim an `--out` dir make it: a
  refusal leaves nothing behind (it left an empty `benchmarks/out/` where it ran)."""
  (tmp_path / "dir.md").mkdir()
  (tmp_path / "notes.txt").write_text("a user's file\n")
  before = _snapshot(tmp_path)
  for script in ("benchmarks/throughput.py", "benchmarks/vs_cpu.py", "benchmarks/scaling.py",
                 "benchmarks/profile_step.py", "benchmarks/solver_outcomes.py",
                 "benchmarks/memory.py", "benchmarks/capability_map.py"):
    _refused(_run(script, "--results", str(tmp_path / "dir.md"), cwd=tmp_path),
             "not a regular file")
  # A --results under a file: its dir could not take the new file.
  _refused(_run("benchmarks/throughput.py", "--results", "notes.txt/RESULTS.md", cwd=tmp_path),
           "notes.txt/RESULTS.md", "not writable")
  _refused(_run("benchmarks/time_to_skill.py", "--climbable-cache", str(tmp_path / "dir.md"),
                "--out", str(tmp_path / "o"), cwd=tmp_path), "not a regular file")
  assert _snapshot(tmp_path) == before


@pytest.mark.parametrize("args, words", [(("--prebuild", "90"), ("--physics-impl warp",)),
                                         (("--physics-impl", "warp", "--prebuild", "37"),
                                          ("--prebuild", "37"))])
def test_profile_prebuild_refuses_what_it_cannot_build_in_one_line(tmp_path, args, words):
  """MJX-JAX has no Warp kernels; sm_37 is no architecture this Warp builds."""
  _refused(_run("benchmarks/profile_step.py", *args, cwd=tmp_path), *words)
  assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("args, words", [(("--tolerance", "0"), ("--tolerance", "0")),
                                         (("--solver", "newtonish"), ("--solver",))])
def test_solver_outcomes_refuses_a_bad_solver_setting_in_one_line(tmp_path, args, words):
  _refused(_run("benchmarks/solver_outcomes.py", *args, cwd=tmp_path), *words)
  assert not list(tmp_path.iterdir())




def test_an_experiments_own_out_dir_is_its_own_again(tmp_path):
  from mjx_flipper.io import errors, outdir
  out = tmp_path / "study"
  outdir.claim(out, "experiments/learning_study")
  (out / "study.md").write_text("a result")
  assert outdir.claim(out, "experiments/learning_study") == out  # Ours: extend it.
  with pytest.raises(errors.InputError, match="experiments/learning_study's output"):
    outdir.claim(out, "experiments/reproduce_paper")  # Another command's.
  assert (out / "study.md").read_text() == "a result"


def test_drive_record_never_replaces_a_users_video(tmp_path):
  video = tmp_path / "holiday.mp4"
  video.write_bytes(b"two weeks in the alps")
  res = _run("mjx_flipper.drive", "--fixed", "--script", "forward 1s", "--record", str(video))
  _refused(res, "--overwrite")
  assert video.read_bytes() == b"two weeks in the alps"


def test_lidar_out_through_a_symlink_writes_where_it_points(tmp_path):
  target = tmp_path / "real"
  target.mkdir()
  link = tmp_path / "link"
  link.symlink_to(target)
  assert _run("terrains.lidar", "--out", str(link)).returncode == 0
  assert link.is_symlink() and (target / "terrain.json").is_file()
  first = (target / "terrain.json").read_text()
  res = _run("terrains.lidar", "--out", str(link), "--overwrite")
  assert res.returncode == 0, res.stderr[-1500:]
  assert link.is_symlink() and (target / "terrain.json").read_text() == first
  assert sorted(p.name for p in tmp_path.iterdir()) == ["link", "real"]  # Nothing left over.


def test_ctrl_c_during_training_is_one_line_with_the_resume_command(tmp_path):
  import signal
  import time
  out = tmp_path / "run"
  proc = subprocess.Popen([sys.executable, "-m", "mjx_flipper.train", *TRAIN[:4], "--steps",
                           "100000", "--state-spec", "tiny", "--no-progress", "--out", str(out)],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
                          env=dict(os.environ, PYTHONPATH=str(ROOT)))
  deadline = time.time() + 300
  while not (out / "episodes.csv").exists() and time.time() < deadline:
    time.sleep(0.2)
  time.sleep(2.0)  # Training now.
  proc.send_signal(signal.SIGINT)
  _, err = proc.communicate(timeout=120)
  lines = [ln for ln in err.splitlines() if ln.strip()]
  assert proc.returncode == 130, err[-1500:]
  assert len(lines) == 1 and f"--resume {out}" in lines[0], err[-1500:]
  # It stopped after the chunk it was in and saved it: the resume command continues the run.
  ticks = max(int(p.name) for p in (out / "checkpoints").iterdir() if p.name.isdigit())
  res = _run("mjx_flipper.train", "--resume", str(out), "--steps", str(ticks + 10),
             "--no-progress")
  assert res.returncode == 0, res.stderr[-1500:]


@pytest.mark.parametrize("script, args, words", [
    ("experiments/generalization_map.py", ("--checkpoint", "no-such-run"), ("no such checkpoint",)),
    ("experiments/reproduce_paper.py", ("--backend", "quantum"), ("quantum",)),
])
def test_refused_experiments_leave_no_out_dir(tmp_path, script, args, words):
  _refused(_run(script, *args, "--out", str(tmp_path / "o"), cwd=tmp_path), *words)
  assert list(tmp_path.iterdir()) == []


# -- a full disk mid-save ----------------------------------------------------------------------
# The child caps the size of any file it writes at 0 bytes (RLIMIT_FSIZE; Python ignores the
# SIGXFSZ that comes with it), so every write that grows a file fails with EFBIG, in orbax's
# writer threads too, as on a full disk (ENOSPC; `cli.WRITE_ERRNOS`). `--cap-at-save N` sets
# the cap just before the Nth checkpoint save, else at the start.
_DISK_FULL = """
import resource, runpy, sys
from mjx_flipper.training import checkpoint
def fill_the_disk():
  resource.setrlimit(resource.RLIMIT_FSIZE, (0, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))
if sys.argv[1] == "--cap-at-save":
  at, save, calls = int(sys.argv[2]), checkpoint.save, []
  def save_on_a_filling_disk(*args):
    calls.append(1)
    if len(calls) == at:
      fill_the_disk()
    return save(*args)
  checkpoint.save = save_on_a_filling_disk
  del sys.argv[1:3]
else:
  fill_the_disk()
runpy.run_module(sys.argv.pop(1), run_name="__main__", alter_sys=True)
"""


def _run_on_a_full_disk(module, *args, cap_at_save=None):
  cap = ("--cap-at-save", str(cap_at_save)) if cap_at_save else ()
  return subprocess.run([sys.executable, "-c", _DISK_FULL, *cap, module, *args],
                        capture_output=True, text=True, timeout=600, cwd=ROOT,
                        env=dict(os.environ, PYTHONPATH=str(ROOT)))


def test_a_full_disk_mid_checkpoint_is_one_line_and_the_run_resumes(tmp_path, checkpointed_run):
  """The second checkpoint's write fails: one line with the resume command, the first
  checkpoint whole; freed, the resume clears what the cut save left and ends as the run that
  never failed did, episode for episode."""
  run = tmp_path / "run"
  args = ("--backend", "cpu", "--num-envs", "2", "--state-spec", "tiny", "--no-progress",
          "--steps", "200", "--terrain", "drops", "--checkpoint-every", "1", "--out", str(run))
  res = _run_on_a_full_disk("mjx_flipper.train", *args, cap_at_save=2)
  _refused(res, "could not write", f"{run / 'checkpoints'}", "File too large",
           f"--resume {run}")
  complete = [p.name for p in (run / "checkpoints").iterdir() if p.name.isdigit()]
  assert len(complete) == 1, complete  # The first.
  res = _run("mjx_flipper.train", "--resume", str(run), "--no-progress")
  assert res.returncode == 0, res.stderr[-1500:]
  assert "Traceback" not in res.stderr
  assert all(p.name.isdigit() for p in (run / "checkpoints").iterdir())  # No temporary left.
  assert (run / "episodes.csv").read_bytes() == (checkpointed_run / "episodes.csv").read_bytes()


def test_a_full_disk_keeps_an_earlier_eval_result_whole(tmp_path, run_dir):
  """`--overwrite` asked to replace an earlier result; the disk refuses the new one: the old
  file stays as it was (written beside and renamed, never cut), and one line says so."""
  out = tmp_path / "e"
  out.mkdir()
  (out / outdir.MARKER).write_text("eval\n")  # An earlier eval's --out.
  (out / "table2.md").write_text("an earlier result")
  before = _snapshot(out)
  res = _run_on_a_full_disk("mjx_flipper.eval", "--checkpoint", str(run_dir), "--envs",
                            "single-step", "--directions", "climb", "--policies", "fixed",
                            "--out", str(out), "--overwrite")
  _refused(res, "could not write", str(out / "table2.md"), "File too large", "--overwrite")
  assert _snapshot(out) == before


def test_a_full_disk_keeps_results_md_whole(tmp_path):
  """A benchmark's `--results` table, appended when the disk has room for part of it: the file
  stays as it was (an append in place would leave a cut row at its end), one line says so."""
  results = tmp_path / "RESULTS.md"
  results.write_text("# Results\n\n| a |\n|---|\n| 1 |\n")
  before = results.read_bytes()
  room_for_a_few_bytes = len(before) + 8
  child = ("import resource, sys; sys.path.insert(0, 'benchmarks'); import common; "
           f"resource.setrlimit(resource.RLIMIT_FSIZE, ({room_for_a_few_bytes}, "
           "resource.getrlimit(resource.RLIMIT_FSIZE)[1])); "
           f"common.append_results_text(__import__('pathlib').Path({str(results)!r}), "
           "'\\n## a new table\\n| b |\\n|---|\\n| 2 |\\n')")
  res = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True,
                       timeout=120, cwd=ROOT, check=False,
                       env=dict(os.environ, PYTHONPATH=str(ROOT)))
  _refused(res, "could not write", str(results), "File too large", "as it was")
  assert results.read_bytes() == before
  assert [p.name for p in tmp_path.iterdir()] == ["RESULTS.md"]  # No temporary left.


def test_benchmarks_ending_at_once_keep_every_results_table(tmp_path):
  """Appends rewrite RESULTS.md beside and rename it; six processes appending at once must
  take turns, or one's rename drops another's table, and the file keeps its mode."""
  results = tmp_path / "RESULTS.md"
  results.write_text("# Results\n")
  results.chmod(0o640)
  child = ("import sys; from pathlib import Path; from mjx_flipper.io import outdir\n"
           "for i in range(30):\n"
           f"  outdir.append_whole(Path({str(results)!r}), f'| {{sys.argv[1]}} | {{i}} |\\n')")
  procs = [subprocess.Popen([sys.executable, "-c", child, str(k)], cwd=ROOT,
                            env=dict(os.environ, PYTHONPATH=str(ROOT))) for k in range(6)]
  assert [p.wait(timeout=120) for p in procs] == [0] * 6
  rows = results.read_text().splitlines()[1:]
  assert sorted(rows) == sorted(f"| {k} | {i} |" for k in range(6) for i in range(30))
  assert results.stat().st_mode & 0o777 == 0o640  # Renamed in, it keeps its permissions.
  assert [p.name for p in tmp_path.iterdir()] == ["RESULTS.md"]


@pytest.mark.parametrize("argv, words", [
    (("--seed=--",), "--seed: expected a value, got '--'"),  # argparse would hand it [].
    (("--episodes=--",), "--episodes: expected a value"),
    (("--out", "a\nb"), "control character"),  # (Relative: it would be made in the cwd.)
])
def test_train_refuses_a_value_argparse_would_pass_unconverted_or_a_name_that_splits_lines(
    tmp_path, run_main, argv, words):
  from mjx_flipper import train
  out = () if "--out" in argv else ("--out", tmp_path / "o")
  rc, _, err = run_main(train.main, *TRAIN, *argv, *out)
  assert rc == 2 and len(err.strip().splitlines()) == 1 and words in err, err
  assert not any(tmp_path.iterdir())


def test_a_path_the_system_refuses_is_one_line(tmp_path, run_main, run_dir):
  from mjx_flipper import export
  long_name = tmp_path / ("x" * 300 + ".npz")  # Past the file system's 255 bytes a name.
  rc, _, err = run_main(export.main, "--checkpoint", run_dir, "--out", long_name)
  assert rc == 2 and len(err.strip().splitlines()) == 1 and "File name too long" in err, err
  assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("args, words", [
    (("--flip-axes=",), "is not x, y or z"),  # Empty is a mistake, not "no flip".
    (("--out-link",), "a link to nothing"),
])
def test_lidar_refuses_an_empty_axes_flag_and_an_out_linked_to_nothing(tmp_path, run_main,
                                                                      args, words):
  from terrains import lidar
  np.save(tmp_path / "c.npy", np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.1], [0.0, 1.0, 0.2]]))
  out = tmp_path / "t"
  if args == ("--out-link",):
    out.symlink_to(tmp_path / "nowhere")
    args = ()
  before = sorted(p.name for p in tmp_path.iterdir())
  rc, _, err = run_main(lidar.main, "--cloud", tmp_path / "c.npy", *args, "--out", out)
  assert rc == 2 and len(err.strip().splitlines()) == 1 and words in err, err
  assert sorted(p.name for p in tmp_path.iterdir()) == before
  assert not (tmp_path / "nowhere").exists()
