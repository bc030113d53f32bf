"""Operator assist: scripted driving with auto flippers, recorded video, bad input."""

import subprocess
import sys

import pytest
from test_eval import rule_table  # noqa: E402  (tests/ is on sys.path via rootdir)

from mjx_flipper import drive
from mjx_flipper.core import spec, task
from mjx_flipper.evaluation import policy
from mjx_flipper.training import checkpoint, policy_files


@pytest.fixture(scope="module")
def rule_run(tmp_path_factory):
  run = tmp_path_factory.mktemp("rule") / "run"
  policy_files.save_table(run, rule_table(), task.EnvConfig(state=spec.TINY))
  return run


def test_parse_script():
  assert drive.parse_script("forward 5s; left 1s\nstop 0.5") == [
      drive.Segment("forward", 5.0), drive.Segment("left", 1.0), drive.Segment("stop", 0.5)]
  for bad in ("fly 2s", "forward", "forward -1s", ""):
    with pytest.raises(drive.ScriptError):
      drive.parse_script(bad)


def test_scripted_operator_drives_over_the_multi_step_stair_with_auto_flippers(rule_run):
  from mjx_flipper.training import checkpoint, policy_files
  q, st = policy_files.load_table(rule_run)
  ctl = policy.table_controller(q, st)
  stair = drive.terrain("multi-step")
  cs, _ = drive.run_script(stair, drive.parse_script("forward 16s"), ctl)
  m = cs.measurement()
  assert cs.reached_goal(m)
  assert m.pos[2] > stair.goal_height  # On the top landing.
  assert len(ctl.decisions) >= 5


def _drive(*args):
  return subprocess.run([sys.executable, "-m", "mjx_flipper.drive", *args],
                        capture_output=True, text=True, timeout=600)


def _gl_available() -> bool:
  probe = ("from mjx_flipper.io import video; video.ensure_backend(); import mujoco; "
           "m = mujoco.MjModel.from_xml_string('<mujoco/>'); mujoco.Renderer(m, 8, 8)")
  return subprocess.run([sys.executable, "-c", probe], capture_output=True).returncode == 0


@pytest.mark.slow
@pytest.mark.skipif(not _gl_available(), reason="no OpenGL backend (install libosmesa6)")
def test_recorded_video_has_the_expected_frame_count(rule_run, tmp_path):
  from mjx_flipper.io import video
  out = tmp_path / "run.mp4"
  res = _drive("--checkpoint", str(rule_run), "--terrain", "single-step", "--script",
               "forward 1s; left 0.5s", "--record", str(out), "--fps", "10")
  assert res.returncode == 0, res.stderr
  assert video.count_frames(out) == 15  # 1.5 s at 10 fps.


@pytest.mark.parametrize("args, message", [
    (["--script", "jump 3s"], "bad script step"),
    (["--checkpoint", "{tmp}/no-such-run", "--script", "forward 1s"], "no such checkpoint"),
    (["--terrain", "{tmp}/mars.ply", "--script", "forward 1s", "--fixed"], "no such file"),
    (["--terrain", "{tmp}", "--script", "forward 1s", "--fixed"], "is a directory"),
    (["--fixed", "--script", "forward 1s", "--record", "{tmp}/holiday.mp4"], "--overwrite"),
    (["--fixed", "--script", "forward 0.001s"], "0.1 s"),
    (["--fixed", "--script", "forward 99999999s"], "3600 s"),
    (["--fixed", "--script", "forward 1s", "--script-file", "{tmp}/binary.txt"], "not both"),
    (["--fixed", "--script-file", "{tmp}/binary.txt"], "not a text file"),
    (["--fixed", "--script", "forward 1s", "--fps", "150", "--record", "{tmp}/new.mp4"],
     "--fps 150"),
    (["--fixed", "--script", "forward 1s", "--record", "/proc/self/run.mp4"], "cannot write"),
])
def test_bad_input_gives_one_line_and_exit_2(args, message, tmp_path, run_main):
  from mjx_flipper import drive
  (tmp_path / "holiday.mp4").write_bytes(b"a user's own video")
  (tmp_path / "binary.txt").write_bytes(b"\x89\xff\xfe\x00forward")
  rc, _, err = run_main(drive.main, *(a.format(tmp=tmp_path) for a in args))
  lines = [ln for ln in err.splitlines() if ln.strip() and "warp" not in ln]
  assert rc == 2 and len(lines) == 1 and message in lines[0], err
  assert (tmp_path / "holiday.mp4").read_bytes() == b"a user's own video"
  assert sorted(p.name for p in tmp_path.iterdir()) == ["binary.txt", "holiday.mp4"]


@pytest.mark.parametrize("fps", [1, 8, 20, 200])
def test_a_script_runs_for_its_own_durations_at_any_frame_rate(fps):
  from mjx_flipper.evaluation import paper
  stair = paper.stair_for("multi-step", "climb", 0)
  cs, frames = drive.run_script(stair, drive.parse_script("forward 1.5s; left 0.5s"), None,
                                None, fps)
  assert cs.data.time == pytest.approx(2.0, abs=1e-9)
  assert frames == 0  # Nothing recorded without --record.


class _FakeWriter:
  """Stands for imageio's MP4 writer: a byte per frame into the file it was given."""

  def __init__(self, path, **_):
    self.path = path

  def append_data(self, frame):
    with open(self.path, "ab") as f:
      f.write(b"frame")

  def close(self):
    pass


class _FakeRenderer:
  def __init__(self, *_):
    pass

  def update_scene(self, data, camera):
    pass

  def render(self):
    return None

  def close(self):
    pass


@pytest.fixture
def recorder_without_gl(monkeypatch):
  """`video.Recorder` as it is, with OpenGL and the MP4 encoder replaced: its file handling
  where there is no display."""
  import imageio.v2
  import mujoco

  from mjx_flipper.io import video
  monkeypatch.setattr(video, "ensure_backend", lambda: None)
  monkeypatch.setattr(mujoco, "Renderer", _FakeRenderer)
  monkeypatch.setattr(imageio.v2, "get_writer", _FakeWriter)
  return lambda path: video.Recorder(None, path)


@pytest.mark.parametrize("stop", [RuntimeError("physics diverged"), KeyboardInterrupt()])
def test_a_recording_stopped_midway_keeps_the_earlier_video_and_leaves_no_partial(
    tmp_path, stop, recorder_without_gl):
  target = tmp_path / "run.mp4"
  target.write_bytes(b"yesterday's video")
  with pytest.raises(type(stop)), recorder_without_gl(target) as rec:
    rec.add(None)
    raise stop
  assert target.read_bytes() == b"yesterday's video"
  assert sorted(p.name for p in tmp_path.iterdir()) == ["run.mp4"]


def test_a_finished_recording_replaces_the_target(tmp_path, recorder_without_gl):
  target = tmp_path / "run.mp4"
  with recorder_without_gl(target) as rec:
    rec.add(None)
    rec.add(None)
  assert rec.frames == 2 and target.read_bytes() == b"frameframe"
  assert sorted(p.name for p in tmp_path.iterdir()) == ["run.mp4"]
