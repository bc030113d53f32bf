"""Point cloud -> stair terrain: a 2.5-D height grid, then box columns both simulators can use.

Steps: keep the band |y| < `band` m around the stair axis; keep the points on horizontal
surfaces (local-plane normals); their z histogram peaks are the levels (median z of each
peak's points); a step edge lies midway between the far end of one level's points and the near
end of the next one's (98th/2nd percentiles, robust to stray points). The result is a
`terrains.stairs.Stair` (one box per run of equal height, so the count stays small) for MJX and
CPU alike, plus a filled, outlier-cleaned height grid for a MuJoCo `hfield` (CPU only: MJX
rangefinders do not see heightfields).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from terrains import stairs as stairs_lib
from terrains.cloud_io import CloudError


@dataclasses.dataclass(frozen=True)
class ReconstructConfig:
  band: float = 0.6  # m either side of the stair axis (y = 0).
  # Working volume along the stair (m, stair frame): points outside are dropped before
  # anything is gridded, so one stray return far away cannot size the grid or the histogram.
  x_range: tuple[float, float] = (-10.0, 30.0)
  z_range: tuple[float, float] = (-3.0, 15.0)
  voxel: float = 0.005  # m; points closer than this are one point (memory bounded by voxels).
  max_neighbours: int = 256  # At most this many neighbours per local plane (evenly thinned).
  chunk: int = 512  # Points whose neighbourhoods are held at once (bounds memory).
  normal_radius: float = 0.08  # m, neighbourhood for the local plane.
  horizontal_cos: float = 0.9  # |normal_z| above this: a horizontal surface.
  z_bin: float = 0.01  # m, histogram bin for levels.
  min_rise: float = 0.05  # m; levels closer than this are one level.
  level_tol: float = 0.03  # m; points this close to a level belong to it.
  min_level_points: int = 20
  cell: float = 0.02  # m, height-grid cell along x and y.
  outlier: float = 0.05  # m from the local median: replaced by it.


@dataclasses.dataclass
class Reconstruction:
  """A reconstructed stair: its box profile and the height grid it came from."""

  stair: stairs_lib.Stair  # climb direction, +x up the stair
  grid: np.ndarray  # (ny, nx) heights, m
  x0: float  # x of grid column 0 (m)
  y0: float
  cell: float

  @property
  def rises(self) -> np.ndarray:
    return np.diff(np.concatenate([[0.0], self.stair.tops]))

  @property
  def treads(self) -> np.ndarray:
    return np.diff(self.stair.edges)


def horizontal_points(points: np.ndarray, cfg: ReconstructConfig) -> np.ndarray:
  """The points whose neighbourhood is a horizontal plane (treads, landings, floor).

  A VLP-16 crosses a riser in a few horizontal lines, one per beam, which make false peaks in
  any z histogram; the local plane's normal (smallest principal axis of the neighbours within
  `normal_radius`) tells treads from risers.
  """
  from scipy.spatial import cKDTree
  tree = cKDTree(points)
  keep = np.zeros(len(points), bool)
  for lo in range(0, len(points), cfg.chunk):
    nbrs = tree.query_ball_point(points[lo:lo + cfg.chunk], cfg.normal_radius)
    for k, idx in enumerate(nbrs):
      if len(idx) < 5:
        continue
      idx = idx[::-(-len(idx) // cfg.max_neighbours)]
      q = points[idx] - points[idx].mean(0)
      _, vecs = np.linalg.eigh(q.T @ q)
      keep[lo + k] = abs(vecs[2, 0]) > cfg.horizontal_cos
  return points[keep]


def working_points(points: np.ndarray, cfg: ReconstructConfig) -> np.ndarray:
  """The points inside the working volume (the band around the stair axis, `x_range`,
  `z_range`), one per `voxel`."""
  x, y, z = points[:, 0], points[:, 1], points[:, 2]
  inside = ((np.abs(y) < cfg.band) & (x >= cfg.x_range[0]) & (x <= cfg.x_range[1])
            & (z >= cfg.z_range[0]) & (z <= cfg.z_range[1]))
  p = points[inside]
  _, first = np.unique(np.floor(p / cfg.voxel).astype(np.int64), axis=0, return_index=True)
  return p[np.sort(first)]


def _edge(band, lo_h, hi_h, lo_x, hi_x, cfg: ReconstructConfig) -> float:
  """x of the riser between two levels: the median x of the points between their heights
  (range noise scatters them symmetrically about the riser plane). Without enough riser
  points, the midpoint between one level's far end and the next one's near end."""
  a, b = np.median(lo_x), np.median(hi_x)
  z, x = band[:, 2], band[:, 0]
  riser = (z > lo_h + cfg.level_tol) & (z < hi_h - cfg.level_tol) & (x > a) & (x < b)
  if riser.sum() >= cfg.min_level_points:
    return float(np.median(x[riser]))
  return float((np.percentile(lo_x, 98) + np.percentile(hi_x, 2)) / 2)


def _levels(z: np.ndarray, cfg: ReconstructConfig) -> np.ndarray:
  bins = np.arange(z.min() - 3 * cfg.z_bin, z.max() + 4 * cfg.z_bin, cfg.z_bin)
  hist, edges = np.histogram(z, bins=bins)
  smooth = np.convolve(hist, np.ones(3) / 3, mode="same")
  centres = (edges[:-1] + edges[1:]) / 2
  is_max = (smooth >= np.roll(smooth, 1)) & (smooth >= np.roll(smooth, -1))
  is_max &= smooth >= cfg.min_level_points / 3
  peaks: list[float] = []
  for i in np.flatnonzero(is_max)[np.argsort(smooth[is_max])[::-1]]:
    if all(abs(centres[i] - p) >= cfg.min_rise for p in peaks):
      peaks.append(centres[i])
  levels = []
  for p in sorted(peaks):
    near = np.abs(z - p) < cfg.level_tol
    if near.sum() >= cfg.min_level_points:
      levels.append(float(np.median(z[near])))
  return np.array(levels)


def height_grid(points: np.ndarray, cfg: ReconstructConfig):
  """Median z per cell (ny, nx) over the band, holes filled along x, outliers replaced."""
  p = points[np.abs(points[:, 1]) < cfg.band]
  x0, y0 = p[:, 0].min(), -cfg.band
  ix = ((p[:, 0] - x0) / cfg.cell).astype(int)
  iy = ((p[:, 1] - y0) / cfg.cell).astype(int)
  nx, ny = ix.max() + 1, int(2 * cfg.band / cfg.cell) + 1
  grid = np.full((ny, nx), np.nan)
  flat = iy * nx + ix
  order = np.argsort(flat)
  uniq, start = np.unique(flat[order], return_index=True)
  for u, zs in zip(uniq, np.split(p[order, 2], start[1:])):
    grid.flat[u] = np.median(zs)
  for row in grid:  # Fill holes along x from the nearest measured cells.
    ok = np.isfinite(row)
    if ok.any():
      row[~ok] = np.interp(np.flatnonzero(~ok), np.flatnonzero(ok), row[ok])
  col = np.nanmedian(grid, axis=0)
  grid = np.where(np.isnan(grid), col[None, :], grid)
  local = np.array([np.median(grid[:, max(0, i - 2):i + 3]) for i in range(nx)])
  grid = np.where(np.abs(grid - local[None, :]) > cfg.outlier, local[None, :], grid)
  return grid, x0, y0


def reconstruct(points: np.ndarray, cfg: ReconstructConfig = ReconstructConfig(),
                n_boxes: int | None = None) -> Reconstruction:
  """A climbing stair (+x up, floor at z = 0) from points (N, 3) already in that frame."""
  band = working_points(points, cfg)
  if len(band) < cfg.min_level_points * 2:
    raise CloudError(f"only {len(band)} distinct points within {cfg.band} m of the stair axis, "
                     f"x in {list(cfg.x_range)}, z in {list(cfg.z_range)} m")
  flat = horizontal_points(band, cfg)
  levels = _levels(flat[:, 2], cfg) if len(flat) else np.array([])
  if len(levels) < 2:
    raise CloudError("no stair-like structure: fewer than two horizontal levels")
  floor = levels[0]
  xs = [flat[np.abs(flat[:, 2] - h) < cfg.level_tol, 0] for h in levels]
  edges = np.array([_edge(band, lo_h, hi_h, lo, hi, cfg)
                    for lo_h, hi_h, lo, hi in zip(levels[:-1], levels[1:], xs[:-1], xs[1:])])
  if np.any(np.diff(edges) <= 0):
    raise CloudError("no stair-like structure: levels do not rise steadily along +x")
  tops = levels[1:] - floor
  n = len(edges)
  n_boxes = n if n_boxes is None else n_boxes
  if n > n_boxes:
    raise CloudError(f"{n} steps found; the terrain holds at most {n_boxes}")
  pad = np.arange(n_boxes).clip(max=n - 1)  # Repeat the last box, as `stairs.stairs` does.
  stair = stairs_lib.Stair(edges[pad] - edges[0], tops[pad], "climb",
                           float(np.mean(np.diff(np.concatenate([[0], tops])))),
                           float(np.mean(np.diff(edges))) if n > 1 else 0.0)
  pts = band - np.array([edges[0], 0.0, floor])
  grid, x0, y0 = height_grid(pts, cfg)
  return Reconstruction(stair, grid, x0, y0, cfg.cell)


def descending(stair: stairs_lib.Stair, n_boxes: int | None = None) -> stairs_lib.Stair:
  """The same stair driven down: mirrored along x, start on the top landing."""
  n = stair.n_steps
  edges, tops = stair.edges[:n], stair.tops[:n]
  new_edges = edges[-1] - edges[::-1]
  new_tops = np.concatenate([tops[::-1][1:], [0.0]])
  new_tops = np.concatenate([[tops[-1]], new_tops[:-1]])
  n_boxes = n if n_boxes is None else n_boxes
  pad = np.arange(n_boxes).clip(max=n - 1)
  return stairs_lib.Stair(new_edges[pad], new_tops[pad], "descend", stair.rise, stair.tread)
