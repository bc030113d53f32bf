"""Point clouds in and out: PLY (ascii/binary, via plyfile), PCD (ascii/binary), XYZ/CSV, NPY.

Every reader returns float64 points (N, 3) in metres or raises `CloudError` with one line.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

FORMATS = (".ply", ".pcd", ".xyz", ".txt", ".csv", ".npy")


class CloudError(ValueError):
  """A file that is not a usable point cloud."""


# Coordinates beyond this (m) are not a scan in metres; they would also overflow the float32
# the terrain's points.npy is written in.
MAX_COORD = 1e30


def _check(points, path) -> np.ndarray:
  if not isinstance(points, np.ndarray):  # e.g. an .npz archive named .npy.
    raise CloudError(f"{path}: not a point array ({type(points).__name__})")
  if points.dtype.fields is not None or not (np.issubdtype(points.dtype, np.integer) or
                                              np.issubdtype(points.dtype, np.floating)):
    raise CloudError(f"{path}: points must be real numbers, got dtype {points.dtype}")
  points = np.asarray(points, dtype=np.float64)
  if points.size == 0:
    raise CloudError(f"{path}: the cloud is empty")
  if points.ndim != 2 or points.shape[1] != 3:
    raise CloudError(f"{path}: expected N x 3 points (x y z), got shape {points.shape}")
  if points.shape[0] == 0:
    raise CloudError(f"{path}: the cloud is empty")
  if not np.all(np.isfinite(points)):
    raise CloudError(f"{path}: {int(np.sum(~np.isfinite(points).all(1)))} points are NaN/inf")
  if np.abs(points).max() > MAX_COORD:
    raise CloudError(f"{path}: {int(np.sum((np.abs(points) > MAX_COORD).any(1)))} points lie "
                     f"beyond {MAX_COORD:g} m; is the cloud in metres?")
  return points


def _read_pcd(path: Path) -> np.ndarray:
  raw = path.read_bytes()
  header, fields, size, types, count, n = {}, [], [], [], [], None
  pos = 0
  while True:
    end = raw.find(b"\n", pos)
    if end < 0:
      raise CloudError(f"{path}: truncated PCD header")
    line = raw[pos:end].decode("ascii", "replace").strip()
    pos = end + 1
    if not line or line.startswith("#"):
      continue
    key, *vals = line.split()
    header[key.upper()] = vals
    if key.upper() == "DATA":
      break
  try:
    fields = header["FIELDS"]
    size = [int(s) for s in header["SIZE"]]
    types = header["TYPE"]
    count = [int(c) for c in header.get("COUNT", ["1"] * len(fields))]
    n = int(header["POINTS"][0])
  except (KeyError, ValueError, IndexError):
    raise CloudError(f"{path}: not a PCD file (missing FIELDS/SIZE/TYPE/POINTS)") from None
  if not {"x", "y", "z"} <= set(fields):
    raise CloudError(f"{path}: PCD has no x y z fields ({' '.join(fields)})")
  if not len(fields) == len(size) == len(types) == len(count):
    raise CloudError(f"{path}: PCD FIELDS, SIZE, TYPE and COUNT differ in length")
  valid = {"F": (4, 8), "I": (1, 2, 4, 8), "U": (1, 2, 4, 8)}
  for f, sz, t in zip(fields, size, types):
    if sz not in valid.get(t.upper(), ()):
      raise CloudError(f"{path}: PCD field {f} has TYPE {t} SIZE {sz}; expected F 4/8, "
                       "I or U 1/2/4/8")
  types = [t.upper() for t in types]
  if n < 0:
    raise CloudError(f"{path}: PCD POINTS is {n}")
  kind = header["DATA"][0].lower()
  names = [f if c == 1 else f"{f}_{i}" for f, c in zip(fields, count) for i in range(c)]
  if kind == "ascii":
    text = raw[pos:].decode("ascii", "replace").split("\n")
    rows = [r.split() for r in text if r.strip()]
    if len(rows) < n or any(len(r) != len(names) for r in rows[:n]):
      raise CloudError(f"{path}: truncated or malformed PCD data")
    table = np.array(rows[:n], dtype=np.float64)
    return np.stack([table[:, names.index(a)] for a in "xyz"], axis=1)
  if kind == "binary":
    code = {"F": "f", "I": "i", "U": "u"}
    dtype = np.dtype([(nm, f"<{code[t]}{s}") for f, s, t, c in zip(fields, size, types, count)
                      for nm in ([f] if c == 1 else [f"{f}_{i}" for i in range(c)])])
    if len(raw) - pos < n * dtype.itemsize:
      raise CloudError(f"{path}: truncated PCD data ({len(raw) - pos} of "
                       f"{n * dtype.itemsize} bytes)")
    table = np.frombuffer(raw, dtype=dtype, count=n, offset=pos)
    return np.stack([table[a].astype(np.float64) for a in "xyz"], axis=1)
  raise CloudError(f"{path}: PCD DATA {kind!r} is not supported (ascii or binary)")


def read(path) -> np.ndarray:
  path = Path(path)
  if path.is_dir():
    raise CloudError(f"{path}: is a directory, not a point-cloud file")
  if not path.is_file():
    raise CloudError(f"{path}: no such file")
  ext = path.suffix.lower()
  try:
    if ext == ".ply":
      import plyfile
      try:
        vertex = plyfile.PlyData.read(str(path))["vertex"]
        points = np.stack([vertex[a] for a in "xyz"], axis=1)
      except (KeyError, ValueError) as e:
        raise CloudError(f"{path}: not a PLY point cloud ({e})") from None
      except Exception as e:  # plyfile raises its own types for truncated data.
        raise CloudError(f"{path}: unreadable PLY ({type(e).__name__}: {e})") from None
    elif ext == ".pcd":
      points = _read_pcd(path)
    elif ext in (".xyz", ".txt", ".csv"):
      delim = "," if ext == ".csv" else None
      with warnings.catch_warnings():  # An empty file is reported below, not warned about.
        warnings.simplefilter("ignore", UserWarning)
        try:
          points = np.loadtxt(path, delimiter=delim, ndmin=2, comments="#")
        except ValueError:  # A header row.
          points = np.loadtxt(path, delimiter=delim, ndmin=2, comments="#", skiprows=1)
      if points.ndim == 2 and points.shape[1] > 3 and points.size:
        points = points[:, :3]  # Extra columns (intensity, ring) are ignored.
    elif ext == ".npy":
      points = np.load(path, allow_pickle=False)
    else:
      raise CloudError(f"{path}: unknown point-cloud format {ext!r}; use {', '.join(FORMATS)}")
  except CloudError:
    raise
  except (ValueError, OSError, UnicodeDecodeError, EOFError) as e:
    raise CloudError(f"{path}: not a readable point cloud ({e})") from None
  return _check(points, path)


def write(path, points: np.ndarray, binary: bool = True) -> None:
  """Writes points (N, 3) in the format of the suffix (PLY/PCD binary unless binary=False)."""
  path = Path(path)
  points = np.asarray(points, dtype=np.float32)
  ext = path.suffix.lower()
  if ext == ".ply":
    import plyfile
    vertex = np.array([tuple(p) for p in points], dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    plyfile.PlyData([plyfile.PlyElement.describe(vertex, "vertex")], text=not binary).write(
        str(path))
  elif ext == ".pcd":
    header = ("# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
              f"WIDTH {len(points)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(points)}\n"
              f"DATA {'binary' if binary else 'ascii'}\n")
    with path.open("wb") as f:
      f.write(header.encode())
      if binary:
        f.write(points.astype("<f4").tobytes())
      else:
        np.savetxt(f, points, fmt="%.6f")
  elif ext in (".xyz", ".txt", ".csv"):
    np.savetxt(path, points, fmt="%.6f", delimiter="," if ext == ".csv" else " ")
  elif ext == ".npy":
    np.save(path, points)
  else:
    raise CloudError(f"{path}: unknown point-cloud format {ext!r}")
