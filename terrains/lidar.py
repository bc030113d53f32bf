"""Scanned stair -> simulation terrain: `python -m terrains.lidar [--cloud FILE] --out DIR`.

Without --cloud, the default simulated VLP-16 scan (`terrains.scan`) of the 7-step stair is
used. Writes, all at once (a failure leaves nothing behind):
  terrain.json                  step edges, tops, rises and treads (m): the box-column terrain
  terrain_boxes.xml             the boxes as MJCF (MJX and C MuJoCo)
  terrain_hfield.xml, hfield.npy  the height grid as a MuJoCo hfield (C MuJoCo only)
  points.npy                    the cloud used, in the stair frame
  reconstruction.png            points vs reconstruction, side and top view
"""

from __future__ import annotations

import argparse
import errno
import functools
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

import mujoco
import numpy as np

from terrains import cloud_io, reconstruct, scan, stairs


def transform(points: np.ndarray, axes: str | None, translate) -> np.ndarray:
  """Reorders/flips axes ("x,z,-y": new x = x, new y = z, new z = -y), then translates."""
  if axes is not None:  # "" too: a flag given empty is a mistake, not "no flip".
    cols = []
    for a in axes.split(","):
      a = a.strip()
      sign = -1.0 if a.startswith("-") else 1.0
      name = a.lstrip("+-")
      if name not in ("x", "y", "z"):
        raise cloud_io.CloudError(f"--flip-axes: {a!r} is not x, y or z (e.g. x,z,-y)")
      cols.append(sign * points[:, "xyz".index(name)])
    if len(cols) != 3 or len({c.lstrip('+-').strip() for c in axes.split(',')}) != 3:
      raise cloud_io.CloudError(f"--flip-axes needs each of x, y, z once, got {axes!r}")
    points = np.stack(cols, axis=1)
  return points + np.asarray(translate or (0.0, 0.0, 0.0))


def default_terrain(seed: int = 0, range_noise: float | None = None) -> reconstruct.Reconstruction:
  """The simulated VLP-16 scan of the 7-step stair, reconstructed."""
  sensor = scan.Vlp16() if range_noise is None else scan.Vlp16(range_noise=range_noise)
  return reconstruct.reconstruct(scan.simulate_scan(sensor=sensor, seed=seed))


@functools.lru_cache(maxsize=1)
def cached_default_terrain() -> reconstruct.Reconstruction:
  return default_terrain()


def load_terrain(cloud: Path | None, axes=None, translate=None) -> reconstruct.Reconstruction:
  if cloud is None:
    return cached_default_terrain()
  return reconstruct.reconstruct(transform(cloud_io.read(cloud), axes, translate))


def boxes_spec(stair: stairs.Stair) -> mujoco.MjSpec:
  spec = mujoco.MjSpec()
  spec.add_material(name="stair")
  spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 1])
  half = [stairs.BOX_LENGTH / 2, stairs.BOX_WIDTH / 2, stairs.BOX_HEIGHT / 2]
  for i, pos in enumerate(stair.box_centers()):
    spec.worldbody.add_geom(name=f"stair_box{i}", type=mujoco.mjtGeom.mjGEOM_BOX, size=half,
                            pos=pos, material="stair")
  return spec


def hfield_spec(t: reconstruct.Reconstruction) -> mujoco.MjSpec:
  spec = mujoco.MjSpec()
  ny, nx = t.grid.shape
  top = max(float(t.grid.max()), 1e-3)
  elevation = np.clip(t.grid / top, 0.0, 1.0)
  spec.add_hfield(name="scan", size=[nx * t.cell / 2, ny * t.cell / 2, top, 0.1], nrow=ny,
                  ncol=nx, userdata=elevation.ravel().tolist())
  spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname="scan",
                          pos=[t.x0 + nx * t.cell / 2, t.y0 + ny * t.cell / 2, 0])
  return spec


def plot(points, t: reconstruct.Reconstruction, path: Path) -> None:
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  fig, (side, top) = plt.subplots(1, 2, figsize=(11, 4))
  sub = points[np.abs(points[:, 1]) < 0.6]
  side.plot(sub[:, 0], sub[:, 2], ",", alpha=0.4, label="points |y| < 0.6 m")
  x = np.linspace(sub[:, 0].min(), np.percentile(sub[:, 0], 99), 800)
  side.set_xlim(x[0], x[-1])
  side.plot(x, t.stair.height_at(x), "r-", lw=1.5, label="reconstruction")
  side.set(xlabel="x (m)", ylabel="z (m)", title="side view", aspect="equal")
  side.legend(loc="upper left", fontsize=8)
  im = top.imshow(t.grid, origin="lower", aspect="equal", cmap="viridis",
                  extent=[t.x0, t.x0 + t.grid.shape[1] * t.cell, t.y0,
                          t.y0 + t.grid.shape[0] * t.cell])
  fig.colorbar(im, ax=top, label="height (m)")
  top.set(xlabel="x (m)", ylabel="y (m)", title="top view: height grid")
  fig.tight_layout()
  fig.savefig(path, dpi=110)
  plt.close(fig)


OUTPUT_FILES = frozenset({"terrain.json", "terrain_boxes.xml", "terrain_hfield.xml",
                          "hfield.npy", "points.npy", "reconstruction.png"})


class OutputError(ValueError):
  """An output path this command must not write (one line)."""


def check_out(out: Path, overwrite: bool) -> None:
  """Refuses an output that exists, unless it is a previous output of this command (only its
  files) and `overwrite` is set. Called before any work; `write` checks again. A symlink is
  followed: the terrain goes where it points, and the link stays."""
  if Path(out).is_symlink() and not Path(out).exists():
    raise OutputError(f"--out {out} is a link to nothing; name a directory")
  out = Path(out).resolve()
  if not out.exists():
    return
  if not out.is_dir():
    raise OutputError(f"--out {out} exists and is not a directory")
  names = {p.name for p in out.iterdir()}
  if not names:
    return
  if not (names <= OUTPUT_FILES and "terrain.json" in names):
    raise OutputError(f"--out {out} exists and holds other files; choose a new or empty dir")
  if not overwrite:
    raise OutputError(f"--out {out} holds a previous terrain; pass --overwrite to replace it")


def write(out: Path, points: np.ndarray, t: reconstruct.Reconstruction,
          overwrite: bool = False) -> None:
  """Writes everything into a temporary sibling of `out`, then renames it into place.

  An existing `out` is replaced only when `check_out` allows it (an empty dir, or a previous
  terrain with `overwrite`); it is moved aside first and removed only once the new one is in
  place, so a failure leaves the old one as it was.
  """
  out = Path(out).resolve()  # Through a symlink: the link itself is never replaced.
  check_out(out, overwrite)
  out.parent.mkdir(parents=True, exist_ok=True)
  tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
  os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes it 0700; a normal dir instead.
  try:
    n = t.stair.n_steps
    (tmp / "terrain.json").write_text(json.dumps({
        "edges": t.stair.edges[:n].tolist(), "tops": t.stair.tops[:n].tolist(),
        "rises": t.rises[:n].tolist(), "treads": t.treads[: n - 1].tolist(),
        "cell": t.cell}, indent=2))
    (tmp / "terrain_boxes.xml").write_text(boxes_spec(t.stair).to_xml())
    (tmp / "terrain_hfield.xml").write_text(hfield_spec(t).to_xml())
    np.save(tmp / "hfield.npy", t.grid)
    np.save(tmp / "points.npy", points.astype(np.float32))
    plot(points, t, tmp / "reconstruction.png")
    old = None
    # Only a previous terrain the user asked to replace is moved aside. Otherwise the rename
    # itself decides: onto nothing or an empty dir it succeeds, onto a terrain another writer
    # put there since `check_out` it fails, and that terrain stays.
    if overwrite and out.is_dir() and any(out.iterdir()):
      old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old.", dir=out.parent))
      os.rename(out, old / "previous")
    try:
      os.rename(tmp, out)
    except OSError as e:
      if old is not None:
        os.rename(old / "previous", out)
      if e.errno in (errno.ENOTEMPTY, errno.EEXIST):
        raise OutputError(f"--out {out}: another process wrote a terrain there meanwhile; "
                          "it is kept") from None
      raise
    except BaseException:
      if old is not None:
        os.rename(old / "previous", out)
      raise
    if old is not None:
      for name in OUTPUT_FILES:  # Only this command's own files, as `check_out` made sure.
        (old / "previous" / name).unlink(missing_ok=True)
      (old / "previous").rmdir()
      old.rmdir()
  except BaseException:
    shutil.rmtree(tmp, ignore_errors=True)
    raise


class _Parser(argparse.ArgumentParser):
  def error(self, message):  # One clear line and exit 2, not the whole usage text.
    self.exit(2, f"{self.prog}: error: {message}\n")


def _umask() -> int:
  mask = os.umask(0)
  os.umask(mask)
  return mask


def _finite(text: str) -> float:
  v = float(text)
  if not np.isfinite(v):
    raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
  return v


def _out_path(text: str) -> Path:
  if not text.strip():
    raise argparse.ArgumentTypeError("an empty path would write into the current directory; "
                                     "name the output")
  if any(ord(c) < 32 for c in text):  # A newline would split every line that names it.
    raise argparse.ArgumentTypeError(f"{text!r} holds a control character; name the output "
                                     "without one")
  return Path(text)


def main(argv=None) -> int:
  p = _Parser(prog="python -m terrains.lidar", description=__doc__.splitlines()[0])
  p.add_argument("--cloud", type=Path, default=None,
                 help=f"point cloud ({', '.join(cloud_io.FORMATS)}), metres; default: simulated")
  p.add_argument("--flip-axes", default=None, metavar="AXES",
                 help="put the stair along +x with z up, e.g. x,z,-y")
  p.add_argument("--translate", type=_finite, nargs=3, default=None, metavar=("X", "Y", "Z"))
  p.add_argument("--out", type=_out_path, required=True,
                 help="a new or empty dir (or a previous output, with --overwrite)")
  p.add_argument("--overwrite", action="store_true",
                 help="replace --out if it holds a previous output of this command")
  a = p.parse_args(argv)
  if a.cloud is None and (a.flip_axes is not None or a.translate is not None):
    print("error: --flip-axes and --translate transform a --cloud; give one", file=sys.stderr)
    return 2
  try:
    check_out(a.out, a.overwrite)  # Before the work: a refused --out costs nothing.
    points = (scan.simulate_scan() if a.cloud is None
              else transform(cloud_io.read(a.cloud), a.flip_axes, a.translate))
    t = reconstruct.reconstruct(points)
    write(a.out, points, t, a.overwrite)
  except (cloud_io.CloudError, OutputError) as e:
    print(f"error: {e}", file=sys.stderr)
    return 2
  except OSError as e:
    print(f"error: cannot write {a.out}: {e.strerror or e}", file=sys.stderr)
    return 2
  n = t.stair.n_steps
  print(f"{n} steps: rises {np.round(t.rises[:n], 3).tolist()} m, treads "
        f"{np.round(t.treads[:n - 1], 3).tolist()} m -> {a.out}")
  return 0


if __name__ == "__main__":
  sys.exit(main())
