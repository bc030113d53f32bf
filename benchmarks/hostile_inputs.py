"""A battery of hostile inputs against every command: each case runs in a fresh copy of a
small base (a 10-tick run, its exported policy, a simulated point cloud), and every file in
it is hashed before and after.

  python benchmarks/hostile_inputs.py --out experiments/out/hostile [--only TEXT ...] [--jobs 2]

A case is handled when the command refuses it in one line (exit non-zero, no traceback, at
most two lines on stderr besides progress bars and argparse's usage) and changes nothing, or,
where the input is fine after all (a symlink to an empty dir, digits Python reads as a
number), when it runs or refuses without a traceback and changes nothing. Writes
`OUT/cases.csv` (one row per case) and prints the share handled; ~25 minutes on 2 cores
(`--only fresh:`: the 468 cases of the second battery, 10 minutes).
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np

from common import ROOT
from mjx_flipper.io import errors, outdir
from mjx_flipper.training import flags

PY = sys.executable
BASE = Path("base")  # Under --out: what every case starts from.


class Case(NamedTuple):
  name: str
  argv: list[str]
  setup: Callable[[Path], object] | None  # Puts the hostile file in the case's dir.
  expect: str  # "refuse", or "any" (running is right too)
  env: dict  # Extra environment ("{d}": the case's dir).
  timeout: float


def cases() -> list[Case]:
  """Every case: the commands' flags, output paths, policy files, point clouds, scripts and
  the environment, each with what handling it right means."""
  found = []

  def case(name, argv, expect="refuse", setup=None, env=None, timeout=40):
    found.append(Case(name, argv, setup, expect, env or {}, timeout))

  M = lambda mod: [PY, "-m", f"mjx_flipper.{mod}"]
  TRAIN = M("train") + [
      "--backend", "cpu", "--num-envs", "2", "--steps", "10", "--state-spec", "tiny",
      "--no-progress"
  ]
  BAD_NUM = ["nan", "inf", "-inf", "abc", "", "1e400", "1e20", "0x1f", "--", "١٢"]
  # -- train numeric flags
  for flag in [
      "--num-envs", "--episodes", "--steps", "--seed", "--threads", "--devices",
      "--checkpoint-every", "--transfer-rate", "--heldout-every", "--heldout-stairs",
      "--heldout-share", "--population", "--member-temperatures", "--validation-stairs",
      "--validate-every", "--validation-stream", "--alpha", "--temperature", "--alpha-end",
      "--temperature-end", "--anneal-episodes", "--epsilon", "--learning-rate", "--horizon",
      "--entropy-cost", "--goal-bonus", "--num-processes", "--process-id", "--count-bonus",
      "--epochs", "--minibatches"
  ]:
    for v in BAD_NUM:
      # Python reads Arabic-Indic digits as the number they are (12): right to accept.
      case(f"train {flag}={v!r}",
           TRAIN + [f"{flag}={v}", "--out", "o"],
           expect="any" if v == "١٢" else "refuse")
    case(f"train {flag}=-1",
         TRAIN + [f"{flag}=-1", "--out", "o"],
         expect="refuse" if flag not in ("--goal-bonus",) else "any")
  for v in ["mars", "", "RANDOM", "random ", "heldout"]:
    case(f"train --terrain {v!r}", TRAIN + ["--terrain", v, "--out", "o"])
  for v in ["quantum", "", "CPU"]:
    case(f"train --backend {v!r}", TRAIN + ["--backend", v, "--out", "o"])
  for v in ["x", "", "localhost", "localhost:0", "localhost:99999", ":1234", "a b:1"]:
    case(f"train --coordinator {v!r}", TRAIN + ["--coordinator", v, "--out", "o"])
  case("train --devices 3 on cpu", TRAIN + ["--devices", "3", "--out", "o"])
  case("train --population 3 with 2 envs", TRAIN + ["--population", "3", "--out", "o"])
  case("train --pbt alone", TRAIN + ["--pbt", "--out", "o"])
  case("train --member-temperatures without population",
       TRAIN + ["--member-temperatures", "1,2", "--out", "o"])
  case("train --member-temperatures 1,,2",
       TRAIN + ["--population", "2", "--member-temperatures", "1,,2", "--out", "o"])
  case("train --member-temperatures wrong count",
       TRAIN + ["--population", "2", "--member-temperatures", "1,2,3", "--out", "o"])
  case("train --validation-stream = test stream",
       TRAIN + ["--population", "2", "--validation-stream", "1902653", "--out", "o"])
  case("train --heldout-stairs with every 0",
       TRAIN + ["--heldout-every", "0", "--heldout-stairs", "4", "--out", "o"])
  case("train --resume and --out", TRAIN + ["--resume", "run", "--out", "o"])
  case("train --resume missing", M("train") + ["--resume", "nope", "--no-progress"])
  case("train --resume a file", M("train") + ["--resume", "p.npz", "--no-progress"])
  case("train --resume CPU run --physics-impl jax",
       M("train") + ["--resume", "run", "--physics-impl", "jax", "--no-progress"])
  case("train --init-from missing", TRAIN + ["--init-from", "nope", "--out", "o"])
  case("train --init-from a non-policy", TRAIN + ["--init-from", "junk.npz", "--out", "o"])
  case("train --algorithm ppo --init-from",
       TRAIN + ["--algorithm", "ppo", "--init-from", "p.npz", "--out", "o"])
  case("train --algorithm ppo --population 2",
       TRAIN + ["--algorithm", "ppo", "--population", "2", "--out", "o"])
  case("train --resume table run as ppo",
       M("train") + ["--resume", "run", "--algorithm", "ppo", "--no-progress"])
  case("train --unknown-flag", TRAIN + ["--wobble", "--out", "o"])
  case("train abbreviation --ou", TRAIN + ["--ou", "o"])

  # -- output paths (train, eval, export, lidar, drive --record)
  def out_setups():
    yield "existing file", "f.txt", lambda d: (d / "f.txt").write_text("user data")
    yield "non-empty dir", "full", lambda d: ((d / "full").mkdir(),
                                              (d / "full" / "keep.txt").write_text("mine"))
    yield "dangling symlink", "link", lambda d: os.symlink(d / "nowhere", d / "link")
    yield "symlink to dir", "dlink", lambda d: (
        (d / "real").mkdir(), os.symlink(d / "real", d / "dlink"))
    yield "under a file", "f.txt/sub", lambda d: (d / "f.txt").write_text("user data")
    yield "empty string", "", None
    yield "newline in name", "a\nb", None
    yield "300-char name", "x" * 300, None
    yield "the run dir", "run", None
    yield "root", "/", None
    yield "dot", ".", None

  for label, out, setup in out_setups():
    ex = "any" if label == "symlink to dir" else "refuse"  # An empty dir, named through a link: followed knowingly.
    case(f"train --out {label}", TRAIN + ["--out", out], setup=setup, expect=ex)
    case(f"eval --out {label}",
         M("eval") + ["--checkpoint", "p.npz", "--envs", "single-step", "--out", out],
         setup=setup,
         expect=ex)
    case(
        f"export --out {label}",
        M("export") + [
            "--checkpoint", "run", "--out", out if out.endswith(".npz") or not out else out + ".npz"
            if label not in ("existing file", "under a file", "dangling symlink", "symlink to dir",
                             "non-empty dir", "the run dir", "root", "dot") else out
        ],
        setup=setup)
    case(f"lidar --out {label}", [PY, "-m", "terrains.lidar", "--cloud", "cloud.npy", "--out", out],
         setup=setup,
         expect=ex)
    case(f"drive --record {label}",
         M("drive") + [
             "--checkpoint", "p.npz", "--terrain", "single-step", "--record", out +
             ("" if out.endswith(".mp4") else ".mp4") if label
             not in ("existing file", "dangling symlink", "symlink to dir", "non-empty dir",
                     "under a file", "the run dir", "root", "dot") else out
         ],
         setup=setup)
  # -- policy files, hostile
  def pol(kind):

    def setup(d):
      src = dict(np.load(d / "p.npz", allow_pickle=False))
      p = d / "bad.npz"
      if kind == "empty":
        p.write_bytes(b"")
      elif kind == "text":
        p.write_text("hello")
      elif kind == "truncated":
        p.write_bytes((d / "p.npz").read_bytes()[:500])
      elif kind == "zip of nothing":
        import zipfile
        zipfile.ZipFile(p, "w").close()
      elif kind.startswith("drop "):
        src.pop(kind[5:])
        np.savez(p, **src)
      elif kind == "nan rows":
        src["states"] = np.array([0], np.int64)
        src["rows"] = np.full((1, 25), np.nan)
        np.savez(p, **src)
      elif kind == "huge rows":
        src["states"] = np.array([0], np.int64)
        src["rows"] = np.full((1, 25), 1e308)
        np.savez(p, **src)
      elif kind == "wrong width":
        src["states"] = np.array([0], np.int64)
        src["rows"] = np.zeros((1, 24))
        np.savez(p, **src)
      elif kind == "state past table":
        src["states"] = np.array([10**9], np.int64)
        src["rows"] = np.zeros((1, 25))
        np.savez(p, **src)
      elif kind == "negative state":
        src["states"] = np.array([-1], np.int64)
        src["rows"] = np.zeros((1, 25))
        np.savez(p, **src)
      elif kind == "duplicate states":
        src["states"] = np.array([0, 0], np.int64)
        src["rows"] = np.zeros((2, 25))
        np.savez(p, **src)
      elif kind == "float states":
        src["states"] = np.array([0.5])
        src["rows"] = np.zeros((1, 25))
        np.savez(p, **src)
      elif kind == "kind network":
        src["kind"] = np.array("network")
        np.savez(p, **src)
      elif kind == "kind unknown":
        src["kind"] = np.array("wobble")
        np.savez(p, **src)
      elif kind == "spec garbage":
        src["spec"] = np.array("{not json")
        np.savez(p, **src)
      elif kind == "robot garbage":
        src["robot"] = np.array('{"friction": 1e300}')
        np.savez(p, **src)
      elif kind == "pickled object":
        src["rows"] = np.array([object()], dtype=object)
        np.savez(p, **src)
      elif kind == "2d kind":
        src["kind"] = np.array(["table", "table"])
        np.savez(p, **src)
      elif kind == "directory":
        p.mkdir()
      elif kind == "upper NPZ":
        shutil.copy(d / "p.npz", d / "P.NPZ")
        return

    return setup

  POLS = [
      "empty", "text", "truncated", "zip of nothing", "drop kind", "drop spec", "drop robot",
      "drop rows", "drop states", "nan rows", "huge rows", "wrong width", "state past table",
      "negative state", "duplicate states", "float states", "kind network", "kind unknown",
      "spec garbage", "robot garbage", "pickled object", "2d kind", "directory"
  ]
  for k in POLS:
    # A file without a kind is a table (files written before networks): read as one.
    case(f"eval policy {k}",
         M("eval") + ["--checkpoint", "bad.npz", "--envs", "single-step", "--out", "e"],
         setup=pol(k),
         expect="any" if k == "drop kind" else "refuse",
         timeout=60)
    case(f"drive policy {k}",
         M("drive") + ["--checkpoint", "bad.npz", "--terrain", "single-step"],
         setup=pol(k),
         expect="any" if k == "drop kind" else "refuse")
    case(f"train --init-from policy {k}",
         TRAIN + ["--init-from", "bad.npz", "--out", "o"],
         setup=pol(k),
         expect="any" if k == "drop kind" else "refuse")
  case("eval policy .NPZ",
       M("eval") + ["--checkpoint", "P.NPZ", "--envs", "single-step", "--out", "e"],
       setup=pol("upper NPZ"),
       expect="any",
       timeout=60)
  # -- eval flags
  EV = M("eval") + ["--checkpoint", "p.npz", "--out", "e"]
  for flag in ["--heldout-stairs", "--heldout-seed", "--tries", "--seeds"]:
    for v in ["nan", "inf", "-1", "abc", "", "1e8", "1e11", "0"]:
      case(f"eval {flag}={v!r}",
           EV + ["--envs", "heldout", f"{flag}={v}"],
           expect="refuse"
           if v != "0" or flag in ("--heldout-stairs", "--tries", "--seeds") else "any")
  for v in ["mars", "", "heldout,heldout", "single-step single-step"]:
    case(f"eval --envs {v!r}", EV + ["--envs", *v.split(" ")])
  for v in ["sideways", "", "climb climb"]:
    case(f"eval --directions {v!r}", EV + ["--envs", "single-step", "--directions", *v.split(" ")])
  for v in ["wobble", "", "greedy greedy"]:
    case(f"eval --policies {v!r}", EV + ["--envs", "single-step", "--policies", *v.split(" ")])
  for v in ["mars", "steps steps"]:
    case(f"eval --heldout-families {v!r}",
         EV + ["--envs", "heldout", "--heldout-families", *v.split(" ")])
  case("eval --cloud missing", EV + ["--envs", "lidar", "--cloud", "nope.npy"])
  case("eval --checkpoint missing",
       M("eval") + ["--checkpoint", "nope", "--envs", "single-step", "--out", "e"])
  case("eval --checkpoint checkpoints dir",
       M("eval") + ["--checkpoint", "run/checkpoints", "--envs", "single-step", "--out", "e"],
       expect="any",
       timeout=60)
  # -- drive flags
  DR = M("drive") + ["--checkpoint", "p.npz"]
  for v in ["nan", "inf", "-1", "0", "abc", "1e9"]:
    case(f"drive --fps {v!r}", DR + ["--terrain", "single-step", "--record", "v.mp4", "--fps", v])
  for v in ["mars", "", "heldout"]:
    case(f"drive --terrain {v!r}", DR + ["--terrain", v])
  for v in ["", "garbage", "1:2:3", "nan:0:0", "40/0", "0:999:0", "-1:40:0", "1e300:40:0"]:
    case(f"drive --script {v!r}",
         DR + ["--terrain", "single-step", "--script", v, "--record", "v.mp4"])

  def script_file(text):
    return lambda d: (d / "s.txt").write_bytes(text)

  for label, text in [("empty", b""), ("binary", b"\x89\xff\x00"), ("garbage", b"hello world\n"),
                      ("nan", b"nan 0 0\n"), ("huge", b"1e300 40 0\n")]:
    case(f"drive --script-file {label}",
         DR + ["--terrain", "single-step", "--script-file", "s.txt", "--record", "v.mp4"],
         setup=script_file(text))
  case("drive --script-file missing",
       DR + ["--terrain", "single-step", "--script-file", "nope.txt"])
  case("drive --script-file a dir", DR + ["--terrain", "single-step", "--script-file", "run"])
  # -- export
  for v in ["-1", "99", "abc", "nan", "1e20"]:
    case(f"export --member {v!r}",
         M("export") + ["--checkpoint", "run", "--out", "x.npz", "--member", v])
  case("export --checkpoint a policy file",
       M("export") + ["--checkpoint", "p.npz", "--out", "x.npz"])
  case("export --checkpoint a step past",
       M("export") + ["--checkpoint", "run/checkpoints/999", "--out", "x.npz"])
  case("export --out .txt", M("export") + ["--checkpoint", "run", "--out", "x.txt"])

  # -- lidar clouds
  def cloud(kind):

    def setup(d):
      p = d / "c.npy"
      pts = np.load(d / "cloud.npy")
      if kind == "empty":
        np.save(p, np.zeros((0, 3)))
      elif kind == "2 cols":
        np.save(p, pts[:, :2])
      elif kind == "nan":
        pts = pts.copy()
        pts[0] = np.nan
        np.save(p, pts)
      elif kind == "inf":
        pts = pts.copy()
        pts[0] = np.inf
        np.save(p, pts)
      elif kind == "huge":
        np.save(p, pts * 1e6)
      elif kind == "one point":
        np.save(p, pts[:1])
      elif kind == "flat":
        pts = pts.copy()
        pts[:, 2] = 0
        np.save(p, pts)
      elif kind == "text":
        p.write_text("1 2 3\n")
      elif kind == "object":
        np.save(p, np.array([object()], dtype=object), allow_pickle=True)
      elif kind == "strings":
        np.save(p, np.array([["a", "b", "c"]]))
      elif kind == "complex":
        np.save(p, pts.astype(complex))
      elif kind == "4d":
        np.save(p, pts[None])

    return setup

  for k in [
      "empty", "2 cols", "nan", "inf", "huge", "one point", "flat", "text", "object", "strings",
      "complex", "4d"
  ]:
    case(f"lidar cloud {k}", [PY, "-m", "terrains.lidar", "--cloud", "c.npy", "--out", "lo"],
         setup=cloud(k),
         expect="refuse" if k not in ("flat",) else "any")
  for v in ["", "q", "xx", "x,x", "xyz", "x y", "X"]:
    case(f"lidar --flip-axes {v!r}",
         [PY, "-m", "terrains.lidar", "--cloud", "cloud.npy", "--out", "lo", f"--flip-axes={v}"],
         expect="refuse" if v not in ("X", "xyz") else "any")
  for v in ["nan", "inf", "abc", "1e300", "1,2", ""]:
    case(f"lidar --translate {v!r}",
         [PY, "-m", "terrains.lidar", "--cloud", "cloud.npy", "--out", "lo", f"--translate={v}"])
  # -- environment
  def plugin(text):
    return lambda d: (d / "plug_x.py").write_text(text)

  for label, text in [
      ("raises", "raise RuntimeError('boom')\n"), ("sys.exit(0)", "import sys; sys.exit(0)\n"),
      ("syntax error", "def (\n"),
      ("registers 0-deg ramp",
       "from terrains import families\nfamilies.register('ramp0', families.Family(kind='ramp', rise=(0.1, 0.2), tread=(0.0, 0.0)))\n"
      )
  ]:
    case(f"train plugin {label}",
         TRAIN + ["--out", "o"],
         setup=plugin(text),
         env={
             "MJX_FLIPPER_PLUGINS": "plug_x",
             "PYTHONPATH": "{d}:" + str(ROOT)
         })
  case("train plugin missing module",
       TRAIN + ["--out", "o"],
       env={"MJX_FLIPPER_PLUGINS": "no_such_mod"})
  case("train plugin empty names",
       TRAIN + ["--out", "o"],
       env={"MJX_FLIPPER_PLUGINS": ",,"},
       expect="any",
       timeout=60)
  case("prebuild cache is a file",
       M("prebuild") + ["--backend", "cpu"],
       setup=lambda d: (d / "cachefile").write_text("x"),
       env={"MJX_FLIPPER_CACHE": "{d}/cachefile"})
  case("prebuild --ou abbreviation", M("prebuild") + ["--ou", "x"])
  case("prebuild --arch bogus", M("prebuild") + ["--arch", "bogus"])

  # -- a run's config.json edited by hand: resume, eval, export and drive read it
  def edit(path, value):

    def setup(d):
      cfg = json.loads((d / "run" / "config.json").read_text())
      node = cfg
      for k in path[:-1]:
        node = node[k]
      if value is KeyError:
        node.pop(path[-1])
      else:
        node[path[-1]] = value
      (d / "run" / "config.json").write_text(json.dumps(cfg))

    return setup

  edits = [
      (("env", "world", "n_boxes"), 10**9), (("env", "world", "n_boxes"), 0),
      (("env", "world", "robot", "friction"), 3.0), (("env", "world", "robot", "timestep"), 0.5),
      (("env", "world", "robot", "flipper_mass"), -1.0),
      (("env", "world", "robot", "flipper_range_deg"), [90.0, -70.0]),
      (("env", "world", "robot", "track_radius"), "0.089"), (("env", "control_dt"), 0.001),
      (("env", "speed"), 100.0), (("env", "episode_time"), 0.01), (("env", "terrain"), "mars"),
      (("env", "state", "attitude_edges"), [10.0, -10.0]), (("env", "reward", "roll_limit"), 0.0),
      (("env", "state"), KeyError), (("num_envs",), "2"), (("num_envs",), 2.0), (("seed",), -1),
      (("version",), 3), (("agent", "config", "alpha"), float("nan")), (("agent", "name"), 7),
      (("population",), 0), (("population",), 5), (("member_temperatures",), ["a"]),
      (("heldout_stairs",), 10**9), (("agent", "config", "count_bonus"), "1"),
      (("agent", "config", "count_bonus"), -1.0), (("agent", "config", "count_bonus"), True),
      (("agent", "config", "gyro_inputs"), True)  # A table has no network inputs.
  ]
  for path, value in edits:
    label = ".".join(path) + "=" + ("deleted" if value is KeyError else json.dumps(value))
    case(f"train --resume config {label}",
         M("train") + ["--resume", "run", "--no-progress"],
         setup=edit(path, value))
    case(f"export config {label}",
         M("export") + ["--checkpoint", "run", "--out", "x.npz"],
         setup=edit(path, value))
    case(f"eval config {label}",
         M("eval") + ["--checkpoint", "run", "--envs", "single-step", "--out", "e"],
         setup=edit(path, value))
  case("config.json garbage bytes",
       M("train") + ["--resume", "run", "--no-progress"],
       setup=lambda d: (d / "run" / "config.json").write_bytes(b"\x89\xff{"))
  case("config.json a list",
       M("export") + ["--checkpoint", "run", "--out", "x.npz"],
       setup=lambda d: (d / "run" / "config.json").write_text("[]"))
  case("config.json a directory",
       M("export") + ["--checkpoint", "run", "--out", "x.npz"],
       setup=lambda d: ((d / "run" / "config.json").unlink(), (d / "run" / "config.json").mkdir()))
  case("episodes.csv garbage",
       M("train") + ["--resume", "run", "--no-progress"],
       setup=lambda d: (d / "run" / "episodes.csv").write_bytes(b"\xff\xfe,,,\n1,2\n"))
  case("checkpoints a file",
       M("train") + ["--resume", "run", "--no-progress"],
       setup=lambda d: (shutil.rmtree(d / "run" / "checkpoints"),
                        (d / "run" / "checkpoints").write_text("x")))
  # -- the experiments' counts and inputs
  SCORE = [PY, str(ROOT / "experiments" / "score_tables.py"), "p.npz", "--out", "s"]
  for flag, v in [("--heldout-stairs", "1e8"), ("--heldout-stairs", "100000000"),
                  ("--lidar-starts", "1000000000000"), ("--second-stairs", "-1"),
                  ("--heldout-families", "mars"), ("--second", "mars")]:
    case(f"score_tables {flag} {v}", SCORE + [flag, v])
  case("score_tables a table that is no policy",
       [PY, str(ROOT / "experiments" / "score_tables.py"), "junk.npz", "--out", "s"])
  case("score_tables a missing table",
       [PY, str(ROOT / "experiments" / "score_tables.py"), "nope.npz", "--out", "s"])

  # -- drive's operator scripts
  for v, ex in [("forward 5s; left 1s", "any"), ("forward -5s", "refuse"),
                ("forward nans", "refuse"), ("forward 1e300s", "refuse"), ("fly 5s", "refuse"),
                ("forward 5", "any"), ("forward 5s;;", "any"), ("forward 99999999s", "refuse"),
                (";", "refuse"), ("forward 0s", "any")]:
    case(f"drive operator script {v!r}",
         DR + ["--terrain", "single-step", "--script", v, "--record", "v.mp4"],
         expect=ex,
         timeout=90)
  # -- point cloud files of every format the LiDAR terrain reads
  def cloud_file(name, data):
    return lambda d: (d / name).write_bytes(data)

  for name, data in [("c.ply", b"ply\nformat garbage\n"),
                     ("c.ply",
                      b"ply\nformat ascii 1.0\nelement vertex 1000000000\nproperty float x\n"
                      b"property float y\nproperty float z\nend_header\n1 2 3\n"),
                     ("c.pcd", b"# .PCD\nVERSION 0.7\nnonsense\n"),
                     ("c.pcd", b"VERSION 0.7\nFIELDS x y\nSIZE 4 4\nTYPE F F\nCOUNT 1 1\nWIDTH 1\n"
                      b"HEIGHT 1\nPOINTS 1\nDATA ascii\n1 2\n"), ("c.xyz", b"1 2\n3 4\n"),
                     ("c.xyz", b"a b c\n"), ("c.csv", b"x,y,z\n"), ("c.txt", b"nan 1 2\n1 2 3\n"),
                     ("c.csv", b"1e400,0,0\n0,0,0\n"), ("c.ply", b"\x93NUMPY not a ply"),
                     ("c.xyz", b""), ("c.las", b"LASF")]:
    case(f"lidar cloud file {name} {data[:24]!r}",
         [PY, "-m", "terrains.lidar", "--cloud", name, "--out", "lo"],
         setup=cloud_file(name, data))
  # -- prebuild's architectures
  for v in ["90,90", "0", "9999", "", "90,", "-90", "sm_90"]:
    case(f"prebuild --arch {v!r}",
         M("prebuild") + [f"--arch={v}"],
         expect="any" if v == "90,90" else "refuse",
         timeout=60)
  # -- scoring and spreading tables
  SC = [PY, str(ROOT / "experiments" / "score_tables.py")]
  case("score_tables a table named summary.tsv",
       SC + ["summary.tsv", "--out", "s"],
       setup=lambda d: shutil.copy(d / "p.npz", d / "summary.tsv"))
  case("score_tables --out a user dir",
       SC + ["p.npz", "--out", "full"],
       setup=lambda d: ((d / "full").mkdir(), (d / "full" / "mine.txt").write_text("x")))
  case("score_tables --out a file", SC + ["p.npz", "--out", "p.npz"])
  case("score_tables a run without checkpoints",
       SC + ["run", "--out", "s"],
       setup=lambda d: shutil.rmtree(d / "run" / "checkpoints"))
  SP = [PY, str(ROOT / "experiments" / "seed_spread.py")]
  case("seed_spread a missing scores dir", SP + ["nope", "--group", "a=s", "--out", "x.md"])
  case("seed_spread --group without =", SP + ["run", "--group", "abc", "--out", "x.md"])
  case("seed_spread --group =x", SP + ["run", "--group", "=x", "--out", "x.md"])
  case("seed_spread --out a dir", SP + ["run", "--group", "a=s", "--out", "run"])
  case("seed_spread scores without summary", SP + ["run", "--group", "a=s", "--out", "x.md"])
  # -- a run's other files
  # The base run has completed no episode, so its log holds nothing to lose: made again.
  case("train --resume episodes.csv deleted",
       M("train") + ["--resume", "run", "--no-progress"],
       setup=lambda d: (d / "run" / "episodes.csv").unlink(),
       expect="any")
  case("train --resume config.json empty",
       M("train") + ["--resume", "run", "--no-progress"],
       setup=lambda d: (d / "run" / "config.json").write_text(""))
  case("train --resume a stray file in checkpoints",
       M("train") + ["--resume", "run", "--no-progress"],
       setup=lambda d: (d / "run" / "checkpoints" / "notes.txt").write_text("x"),
       expect="any",
       timeout=90)
  case("export --checkpoint config.json",  # A file in a run names its run.
       M("export") + ["--checkpoint", "run/config.json", "--out", "x.npz"],
       expect="any")
  case("export --checkpoint the checkpoints dir",
       M("export") + ["--checkpoint", "run/checkpoints", "--out", "x.npz"],
       expect="any")
  case("export --out under a missing dir",
       M("export") + ["--checkpoint", "run", "--out", "no/such/x.npz"],
       expect="any")
  for v in ["", ",", "steps,,kerbs"]:  # A doubled comma reads as one: its meaning is plain.
    ex = "any" if v == "steps,,kerbs" else "refuse"
    case(f"eval --heldout-families {v!r}", EV + ["--envs", "heldout", f"--heldout-families={v}"],
         expect=ex)
    case(f"eval --envs {v!r} (empty parts)", EV + [f"--envs={v}"], expect=ex)
  for flag, v in [("--schedule", "sideways"), ("--state-spec", "huge"), ("--agent", "genius"),
                  ("--algorithm", "dqn"), ("--duplicates", "maybe"), ("--physics-impl", "cuda")]:
    case(f"train {flag} {v}", TRAIN + [flag, v, "--out", "o"])
  # An on/off flag given a value, and a network-only flag given to a table.
  case("train --gyro-inputs=1", TRAIN + ["--algorithm", "ppo", "--gyro-inputs=1", "--out", "o"])
  case("train --gyro-inputs (table)", TRAIN + ["--gyro-inputs", "--out", "o"])
  for flag, v in [("--epochs", "0"), ("--epochs", "101"), ("--minibatches", "0"),
                  ("--minibatches", "4097"), ("--minibatches", "2.5")]:
    case(f"train {flag} {v} (ppo)", TRAIN + ["--algorithm", "ppo", flag, v, "--out", "o"])
  case("train --minibatches (table)", TRAIN + ["--minibatches", "8", "--out", "o"])
  CAP = [PY, str(ROOT / "benchmarks" / "capability_map.py"), "--out", "m"]
  for v in ["5", "0", "-1", "nan", "abc"]:
    case(f"capability_map --friction {v}", CAP + ["--friction", v])

  # -- "fresh:": a second battery, written after every case above was handled, of inputs none
  # of the code was fixed against: other spellings of no-number, other hand edits, scripts.
  NOT_NUMBERS = ["+nan", "NaN", "Infinity", "-Infinity", "0b11", "1/2", "true", "None", "\u00bd",
                 "4,5", "  "]
  train_numeric = [
      "--num-envs", "--episodes", "--steps", "--seed", "--threads", "--devices",
      "--checkpoint-every", "--transfer-rate", "--heldout-every", "--heldout-stairs",
      "--heldout-share", "--population", "--member-temperatures", "--validation-stairs",
      "--validate-every", "--validation-stream", "--alpha", "--temperature", "--alpha-end",
      "--temperature-end", "--anneal-episodes", "--epsilon", "--learning-rate", "--horizon",
      "--entropy-cost", "--goal-bonus", "--num-processes", "--process-id", "--count-bonus",
      "--epochs", "--minibatches"
  ]
  for flag in train_numeric:
    for v in NOT_NUMBERS:
      if flag == "--member-temperatures" and v == "4,5":
        continue  # Two temperatures: a list, as the flag reads it.
      ppo = ["--algorithm", "ppo"] if flag in ("--learning-rate", "--horizon", "--entropy-cost",
                                               "--epochs", "--minibatches") else []
      case(f"fresh: train {flag}={v!r}", TRAIN + ppo + [f"{flag}={v}", "--out", "o"])
  for flag in ["--heldout-stairs", "--heldout-seed", "--tries", "--seeds"]:
    for v in ["+nan", "Infinity", "0b11", "true", "9" * 40, "1/2"]:
      case(f"fresh: eval {flag}={v!r}", EV + ["--envs", "heldout", f"{flag}={v}"])
  for v in ["+nan", "Infinity", "0b11", "true", "9" * 40, "1/2"]:
    case(f"fresh: drive --fps={v!r}",
         DR + ["--terrain", "single-step", "--record", "v.mp4", f"--fps={v}"])
    case(f"fresh: export --member={v!r}",
         M("export") + ["--checkpoint", "run", "--out", "x.npz", f"--member={v}"])
    for flag in ["--heldout-stairs", "--lidar-starts", "--second-stairs"]:
      case(f"fresh: score_tables {flag}={v!r}", SCORE + [f"{flag}={v}"])
  fresh_edits = [
      (("env", "speed"), -1.0), (("env", "world", "robot", "friction"), 0.0), (("seed",), 1.5),
      (("seed",), True), (("num_envs",), 0), (("num_envs",), True),
      (("agent", "config", "temperature"), 0.0), (("agent", "config", "alpha"), 2.0),
      (("agent", "config", "gamma"), 1.5), (("agent", "config", "epsilon"), -0.1),
      (("env", "state", "rangefinders"), [99]), (("env", "reward", "goal_bonus"), float("inf")),
      (("env", "schedule"), "sideways"), (("backend",), "gpu"), (("agent", "preset"), 5),
      (("env", "world", "robot", "track_radius"), 0.0),
      (("env", "state", "horizontal_edges"), "abc"), (("agent", "config", "anneal_episodes"), -5),
      (("env", "control_dt"), None), (("env", "world", "n_boxes"), 2.5), (("agent", "config"), []),
      (("env", "reward", "pitch_change_penalties"), [0.0, "x", -5.0, -10.0])
  ]
  for path, value in fresh_edits:
    label = ".".join(path) + "=" + json.dumps(value)
    case(f"fresh: train --resume config {label}",
         M("train") + ["--resume", "run", "--no-progress"], setup=edit(path, value))
    case(f"fresh: export config {label}",
         M("export") + ["--checkpoint", "run", "--out", "x.npz"], setup=edit(path, value))
    case(f"fresh: eval config {label}",
         M("eval") + ["--checkpoint", "run", "--envs", "single-step", "--out", "e"],
         setup=edit(path, value))
  for v, ex in [("FORWARD 5s", "any"), ("forward 5s; fly", "refuse"), ("forward 5ss", "refuse"),
                ("forward 0x5s", "refuse"), ("forward infs", "refuse"), ("left 1e-9s", "any"),
                ("forward 5s left 1s", "refuse"), ("forward,5s", "refuse")]:
    case(f"fresh: drive operator script {v!r}",
         DR + ["--terrain", "single-step", "--script", v, "--record", "v.mp4"], expect=ex,
         timeout=90)

  return found


def snapshot(d: Path) -> dict:
  out = {}
  for p in sorted(d.rglob("*")):
    if p.is_symlink():
      out[str(p.relative_to(d))] = "link:" + os.readlink(p)
    elif p.is_file():
      out[str(p.relative_to(d))] = hashlib.sha256(p.read_bytes()).hexdigest()
    elif p.is_dir():
      out[str(p.relative_to(d))] = "dir"
  return out


def run_case(c: Case, base: Path, d: Path) -> dict:
  """Runs `c` in `d` (a fresh copy of `base`) and classifies what it did."""
  shutil.copytree(base, d, symlinks=True)
  if c.setup:
    c.setup(d)
  before = snapshot(d)
  env = dict(os.environ, HOME=str(d / "home"), PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu")
  env.update({k: v.replace("{d}", str(d)) for k, v in c.env.items()})
  try:
    r = subprocess.run(c.argv, cwd=d, env=env, capture_output=True, text=True, timeout=c.timeout)
    rc, err = r.returncode, r.stderr
  except subprocess.TimeoutExpired as x:
    rc = "timeout"
    err = x.stderr.decode(errors="replace") if isinstance(x.stderr, bytes) else x.stderr or ""
  after = snapshot(d)
  changed = sorted(k for k in before if before[k] != after.get(k))
  lines = [
      ln for ln in err.replace("\r", "\n").splitlines()
      if ln.strip() and "%|" not in ln and not ln.startswith(("usage:", "  "))
  ]
  tb = "Traceback" in err
  if c.expect == "refuse":
    ok = rc not in (0, "timeout") and not tb and len(lines) <= 2 and not changed
  else:
    ok = not tb and not changed and rc in (0, 2, "timeout")
  why = ("" if ok else "traceback" if tb else "changed " +
         ",".join(changed)[:80] if changed else f"exit {rc}" if rc in (
             0, "timeout") or c.expect != "refuse" else f"{len(lines)} lines")
  shutil.rmtree(d, ignore_errors=True)
  return dict(case=c.name,
              expect=c.expect,
              exit=rc,
              handled=ok,
              why=why,
              last_line=(lines[-1] if lines else "")[:200])


def make_base(base: Path) -> None:
  """A 10-tick cpu run (`run/`), its policy (`p.npz`), a simulated scan (`cloud.npy`) and a
  file that is no policy (`junk.npz`)."""
  from tqdm import tqdm

  from terrains import scan
  base.mkdir(parents=True)
  env = dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu")
  with tqdm(total=3, unit="step", desc=f"base run in {base}") as bar:  # About 12 s.
    for argv in ([
        "train", "--backend", "cpu", "--num-envs", "2", "--steps", "10", "--state-spec", "tiny",
        "--no-progress", "--out", "run"
    ], ["export", "--checkpoint", "run", "--out", "p.npz"]):
      subprocess.run([PY, "-m", f"mjx_flipper.{argv[0]}", *argv[1:]],
                     cwd=base,
                     env=env,
                     check=True,
                     capture_output=True)
      bar.update()
    np.save(base / "cloud.npy", scan.simulate_scan())
    (base / "junk.npz").write_bytes(b"PK not a zip")
    bar.update()


def main() -> None:
  p = flags.Parser(description=__doc__.splitlines()[0])
  p.add_argument("--out", type=flags.out_path, default=Path("experiments/out/hostile_inputs"))
  p.add_argument("--only", nargs="+", default=[""], metavar="TEXT",
                 help="run the cases whose name holds one of these texts")
  p.add_argument("--jobs", type=flags.positive_int, default=2)
  a = p.parse_args()
  selected = [c for c in cases() if any(t in c.name for t in a.only)]
  if not selected:
    raise errors.InputError(f"--only {' '.join(a.only)!r}: no case's name holds one")
  outdir.claim(a.out, "benchmarks/hostile_inputs")
  base = a.out / BASE
  shutil.rmtree(base, ignore_errors=True)  # Ours (the claim): remade from this code.
  make_base(base)
  from tqdm import tqdm
  rows = []
  with ThreadPoolExecutor(a.jobs) as ex:
    jobs = ex.map(lambda ic: run_case(ic[1], base, a.out / "work" / f"c{ic[0]}"),
                  enumerate(selected))
    for row in tqdm(jobs, total=len(selected), unit="case", desc="hostile inputs"):
      rows.append(row)
      if not row["handled"]:
        tqdm.write(f"not handled: {row['case']!r}: {row['why']} | {row['last_line']}")
  with outdir.atomic(a.out / "cases.csv") as tmp, tmp.open("w", newline="") as f:
    w = csv.DictWriter(f, fieldnames=list(rows[0]), lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
  n_ok = sum(r["handled"] for r in rows)
  print(f"handled {n_ok} of {len(rows)} ({n_ok / len(rows):.1%}); wrote {a.out / 'cases.csv'}")


if __name__ == "__main__":
  errors.run(main)
