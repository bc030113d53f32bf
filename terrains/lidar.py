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
import functools
import json
import shutil
import sys
import tempfile
from pathlib import Path

import mujoco
import numpy as np

from terrains import cloud_io, reconstruct, scan, stairs


def transform(points: np.ndarray, axes: str | None, translate) -> np.ndarray:
  """Reorders/flips axes ("x,z,-y": new x = x, new y = z, new z = -y), then translates."""
  if axes:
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


def default_terrain(seed: int = 0, range_noise: float | None = None) -> reconstruct.Terrain:
  """The simulated VLP-16 scan of the 7-step stair, reconstructed."""
  sensor = scan.Vlp16() if range_noise is None else scan.Vlp16(range_noise=range_noise)
  return reconstruct.reconstruct(scan.simulate_scan(sensor=sensor, seed=seed))


@functools.lru_cache(maxsize=1)
def cached_default_terrain() -> reconstruct.Terrain:
  return default_terrain()


def load_terrain(cloud: Path | None, axes=None, translate=None) -> reconstruct.Terrain:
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


def hfield_spec(t: reconstruct.Terrain) -> mujoco.MjSpec:
  spec = mujoco.MjSpec()
  ny, nx = t.grid.shape
  top = max(float(t.grid.max()), 1e-3)
  elevation = np.clip(t.grid / top, 0.0, 1.0)
  spec.add_hfield(name="scan", size=[nx * t.cell / 2, ny * t.cell / 2, top, 0.1], nrow=ny,
                  ncol=nx, userdata=elevation.ravel().tolist())
  spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname="scan",
                          pos=[t.x0 + nx * t.cell / 2, t.y0 + ny * t.cell / 2, 0])
  return spec


def plot(points, t: reconstruct.Terrain, path: Path) -> None:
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


def write(out: Path, points: np.ndarray, t: reconstruct.Terrain) -> None:
  """Writes everything into a temporary sibling of `out`, then renames it into place."""
  out = Path(out)
  out.parent.mkdir(parents=True, exist_ok=True)
  tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
  try:
    n = int(np.sum(np.diff(t.stair.edges) > 0)) + 1
    (tmp / "terrain.json").write_text(json.dumps({
        "edges": t.stair.edges[:n].tolist(), "tops": t.stair.tops[:n].tolist(),
        "rises": t.rises[:n].tolist(), "treads": t.treads[: n - 1].tolist(),
        "cell": t.cell}, indent=2))
    (tmp / "terrain_boxes.xml").write_text(boxes_spec(t.stair).to_xml())
    (tmp / "terrain_hfield.xml").write_text(hfield_spec(t).to_xml())
    np.save(tmp / "hfield.npy", t.grid)
    np.save(tmp / "points.npy", points.astype(np.float32))
    plot(points, t, tmp / "reconstruction.png")
    if out.exists():
      shutil.rmtree(out)
    tmp.rename(out)
  except BaseException:
    shutil.rmtree(tmp, ignore_errors=True)
    raise


def main(argv=None) -> int:
  from mjx_flipper.train import _Parser
  p = _Parser(prog="python -m terrains.lidar", description=__doc__.splitlines()[0])
  p.add_argument("--cloud", type=Path, default=None,
                 help=f"point cloud ({', '.join(cloud_io.FORMATS)}), metres; default: simulated")
  p.add_argument("--flip-axes", default=None, metavar="AXES",
                 help="put the stair along +x with z up, e.g. x,z,-y")
  p.add_argument("--translate", type=float, nargs=3, default=None, metavar=("X", "Y", "Z"))
  p.add_argument("--out", type=Path, required=True)
  a = p.parse_args(argv)
  try:
    points = (scan.simulate_scan() if a.cloud is None
              else transform(cloud_io.read(a.cloud), a.flip_axes, a.translate))
    t = reconstruct.reconstruct(points)
    write(a.out, points, t)
  except cloud_io.CloudError as e:
    print(f"error: {e}", file=sys.stderr)
    return 2
  n = int(np.sum(np.diff(t.stair.edges) > 0)) + 1
  print(f"{n} steps: rises {np.round(t.rises[:n], 3).tolist()} m, treads "
        f"{np.round(t.treads[:n - 1], 3).tolist()} m -> {a.out}")
  return 0


if __name__ == "__main__":
  sys.exit(main())
