"""LiDAR terrain: simulated scan -> reconstruction, cloud formats, bad input, simulation use."""

import json
import subprocess
import sys

import mujoco
import numpy as np
import pytest

from mjx_flipper.core import world
from mjx_flipper.physics import sim
from terrains import cloud_io, reconstruct, scan, stairs


@pytest.fixture(scope="module")
def scanned():
  truth = stairs.stairs(**scan.LIDAR_STAIR)
  points = scan.simulate_scan(truth, seed=1)  # Range noise 2.5 cm, 2 % dropouts.
  return truth, points, reconstruct.reconstruct(points)


def test_reconstructed_rises_and_treads_match_the_scanned_stair(scanned):
  truth, points, terrain = scanned
  assert scan.Vlp16().range_noise >= 0.02
  n = scan.LIDAR_STAIR["n_steps"]
  np.testing.assert_allclose(terrain.rises[:n], truth.rise, atol=0.02)
  np.testing.assert_allclose(terrain.treads[: n - 1], truth.tread, atol=0.02)
  np.testing.assert_allclose(terrain.stair.tops[:n], truth.tops[:n], atol=0.02)


@pytest.mark.parametrize("name, binary", [("c.ply", True), ("c.ply", False), ("c.pcd", True),
                                          ("c.pcd", False), ("c.xyz", False), ("c.csv", False),
                                          ("c.npy", True)])
def test_cloud_round_trip(tmp_path, name, binary):
  pts = np.random.default_rng(0).normal(size=(257, 3)).astype(np.float32)
  cloud_io.write(tmp_path / name, pts, binary=binary)
  np.testing.assert_allclose(cloud_io.read(tmp_path / name), pts, atol=1e-6)


def _lidar(*args):
  return subprocess.run([sys.executable, "-m", "terrains.lidar", *args], capture_output=True,
                        text=True, timeout=300)


@pytest.mark.slow
def test_cli_writes_the_terrain(tmp_path, scanned):
  _, points, _ = scanned
  cloud_io.write(tmp_path / "scan.ply", points)
  out = tmp_path / "terrain"
  res = _lidar("--cloud", str(tmp_path / "scan.ply"), "--out", str(out))
  assert res.returncode == 0, res.stderr
  assert "7 steps" in res.stdout
  for f in ("terrain.json", "terrain_boxes.xml", "terrain_hfield.xml", "hfield.npy",
            "points.npy", "reconstruction.png"):
    assert (out / f).is_file()
  hfield = mujoco.MjModel.from_xml_path(str(out / "terrain_hfield.xml"))
  assert hfield.nhfield == 1


@pytest.mark.slow
def test_axes_flip_puts_a_cloud_in_the_stair_frame(tmp_path, scanned):
  truth, points, terrain = scanned
  truth_tops = lambda n: truth.tops[:n]
  y_up = np.stack([points[:, 0], points[:, 2], -points[:, 1]], axis=1)  # A y-up scanner.
  cloud_io.write(tmp_path / "yup.npy", y_up)
  res = _lidar("--cloud", str(tmp_path / "yup.npy"), "--flip-axes", "x,-z,y",
               "--out", str(tmp_path / "t"))
  assert res.returncode == 0, res.stderr
  # Flipped back, the y-up cloud is the z-up scan: the same stair as the scan's own terrain.
  got = json.loads((tmp_path / "t" / "terrain.json").read_text())
  n = scan.LIDAR_STAIR["n_steps"]
  assert len(got["rises"]) == n
  np.testing.assert_allclose(got["rises"], terrain.rises[:n], atol=0.01)
  np.testing.assert_allclose(got["edges"], terrain.stair.edges[:n], atol=0.01)
  np.testing.assert_allclose(got["tops"], truth_tops(n), atol=0.02)
  # Unflipped, the y-up cloud is no stair along +x with z up.
  res = _lidar("--cloud", str(tmp_path / "yup.npy"), "--out", str(tmp_path / "u"))
  assert res.returncode == 2 or json.loads((tmp_path / "u" / "terrain.json").read_text()) != got


def _bad_files(tmp_path):
  (tmp_path / "empty.xyz").write_text("")
  (tmp_path / "nan.xyz").write_text("0 0 0\n1 nan 2\n")
  (tmp_path / "cols.csv").write_text("1,2\n3,4\n")
  flat = np.random.default_rng(0).uniform(-2, 2, size=(5000, 3)) * [1, 1, 0]
  np.save(tmp_path / "flat.npy", flat)
  cloud_io.write(tmp_path / "full.ply", np.random.default_rng(1).normal(size=(500, 3)))
  data = (tmp_path / "full.ply").read_bytes()
  (tmp_path / "trunc.ply").write_bytes(data[: len(data) // 2])
  (tmp_path / "text.pcd").write_text("hello, this is not a point cloud\n")
  return {"empty.xyz": "empty", "nan.xyz": "NaN", "cols.csv": "N x 3",
          "flat.npy": "no stair-like structure", "trunc.ply": "PLY", "text.pcd": "PCD"}


@pytest.mark.slow
def test_bad_clouds_give_one_line_exit_2_and_no_output(tmp_path):
  for name, message in _bad_files(tmp_path).items():
    out = tmp_path / f"out_{name}"
    res = _lidar("--cloud", str(tmp_path / name), "--out", str(out))
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert res.returncode == 2 and len(lines) == 1 and message in lines[0], (name, res.stderr)
    assert not out.exists()
    assert not list(tmp_path.glob(f".out_{name}.*"))  # No half-written temporary either.


@pytest.mark.slow
def test_reconstructed_terrain_runs_in_mujoco_and_mjx(scanned):
  _, _, terrain = scanned
  cs = sim.CpuSim(terrain.stair)
  tr = cs.run(sim.fixed(0, 0), 2.0)
  assert np.all(np.isfinite(cs.data.qpos)) and tr.pos[-1, 0] > tr.pos[0, 0] + 0.2
  import jax
  from mujoco import mjx
  mx = mjx.put_model(cs.model)
  dx = jax.jit(lambda d: jax.lax.fori_loop(0, 20, lambda _, x: mjx.step(mx, x), d))(
      mjx.put_data(cs.model, cs.data))
  assert np.all(np.isfinite(np.asarray(dx.qpos)))
  descend = sim.CpuSim(reconstruct.descending(terrain.stair))
  assert descend.measurement().pos[2] > terrain.stair.tops.max()  # Starts on the top landing.
  assert world.Ids.of(descend.model).box_geoms.size == terrain.stair.n_boxes


def _pcd(tmp_path, fields="x y z", size="4 4 4", types="F F F", points="2"):
  header = (f"VERSION 0.7\nFIELDS {fields}\nSIZE {size}\nTYPE {types}\nCOUNT 1 1 1\nWIDTH 2\n"
            f"HEIGHT 1\nPOINTS {points}\nDATA binary\n").encode()
  (tmp_path / "c.pcd").write_bytes(header + np.zeros(6, "<f4").tobytes())
  return tmp_path / "c.pcd"


@pytest.mark.parametrize("make, message", [
    (lambda d: np.save(d / "c.npy", np.array([["a", "b", "c"]] * 4)), "real numbers"),
    (lambda d: np.save(d / "c.npy", np.zeros(4, [("x", "f4"), ("y", "f4"), ("z", "f4")])),
     "real numbers"),
    (lambda d: np.save(d / "c.npy", np.zeros((4, 3), complex)), "real numbers"),
    (lambda d: (np.savez(d / "c.npz", a=np.zeros((4, 3))), (d / "c.npz").rename(d / "c.npy")),
     "not a point array"),
    (lambda d: np.save(d / "c.npy", np.full((4, 3), 1e300)), "metres"),
    (lambda d: _pcd(d, types="X X X"), "TYPE X"),
    (lambda d: _pcd(d, size="3 3 3"), "SIZE 3"),
    (lambda d: _pcd(d, points="-5"), "POINTS is -5"),
])
def test_malformed_clouds_are_one_clear_error(tmp_path, make, message):
  make(tmp_path)
  path = next(tmp_path.glob("c.*"))
  with pytest.raises(cloud_io.CloudError, match=message):
    cloud_io.read(path)


@pytest.mark.parametrize("args", [("--flip-axes", "x,-z,y"), ("--flip-axes=",),
                                  ("--translate", "0", "0", "1")])
def test_transform_flags_without_a_cloud_are_refused(tmp_path, run_main, args):
  from terrains import lidar
  rc, _, err = run_main(lidar.main, *args, "--out", tmp_path / "t")
  assert rc == 2 and "--cloud" in err and len(err.strip().splitlines()) == 1, err
  assert not (tmp_path / "t").exists()


def test_a_terrain_another_writer_put_at_out_meanwhile_is_kept(tmp_path, scanned, monkeypatch):
  from terrains import lidar
  _, points, terrain = scanned
  out = tmp_path / "t"
  lidar.write(out, points, terrain)
  first = (out / "points.npy").read_bytes()
  # The second writer checked --out before the first one finished (a race): its rename
  # fails onto the first one's terrain, which stays; it leaves no temporary behind.
  monkeypatch.setattr(lidar, "check_out", lambda *_: None)
  with pytest.raises(lidar.OutputError, match="another process"):
    lidar.write(out, points + 0.01, terrain)
  assert (out / "points.npy").read_bytes() == first
  assert sorted(p.name for p in tmp_path.iterdir()) == ["t"]


def test_an_empty_out_is_refused(run_main):
  from terrains import lidar
  rc, _, err = run_main(lidar.main, "--out", "")
  assert rc == 2 and "current directory" in err
