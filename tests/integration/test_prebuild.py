"""`python -m mjx_flipper.prebuild`: MuJoCo Warp's CUDA kernels built without a GPU, where a GPU
run of the same program looks them up (a bare GPU's cold start)."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from mjx_flipper import prebuild

ROOT = Path(__file__).resolve().parents[2]

TOY = '''
import warp as wp

@wp.kernel
def scale(x: wp.array(dtype=float), s: float):
  i = wp.tid()
  x[i] = x[i] * s
'''

# A module whose own block size is 128: a GPU's occupancy query loads it at that size.
TOY_OCCUPANCY = '''
import warp as wp
wp.set_module_options({"block_dim": 128})

@wp.kernel
def shift(x: wp.array(dtype=float), s: float):
  i = wp.tid()
  x[i] = x[i] + s
'''

# Launches the toy kernel on Warp's CPU device three ways, under the prebuilder (argv[1] == 1)
# or not; then prints, for the block sizes a GPU launch would have, whether an sm_90 CUBIN and
# PTX sit where Warp's own lookup for that launch on an sm_90 GPU reads them.
SCRIPT = '''
import sys
from mjx_flipper.io import cache
cache.enable_warp_cache()
import warp as wp
wp.init()
import toy, toy_occupancy
from mjx_flipper import prebuild
b = prebuild.Prebuilder((90,))
if sys.argv[1] == "1":
  x = wp.zeros(8, dtype=float, device="cpu")
  with b.launches():
    wp.launch(toy.scale, dim=8, inputs=[x, 2.0], device="cpu")
    wp.launch(toy.scale, dim=8, inputs=[x, 2.0], device="cpu", block_dim=64)
    wp.launch_tiled(toy.scale, dim=[1], inputs=[x, 2.0], device="cpu", block_dim=32)
    assert wp.get_suggested_block_size(toy_occupancy.shift, "cpu") == (1, 1)
b.finish()
print("built", len(b.built), "cached", len(b.cached), "failed", b.failed)
import os
for name, m in (("block", toy.scale.module), ("occupancy block", toy_occupancy.shift.module)):
  for bd in (32, 64, 128, 256):
    d = os.path.join(wp.config.kernel_cache_dir, m.get_module_identifier(bd))
    found = [os.path.exists(os.path.join(d, m._get_compile_output_name(None, 90, "", ptx, block_dim=bd)))
             and os.path.exists(os.path.join(d, m._get_meta_name(block_dim=bd))) for ptx in (False, True)]
    print(name, bd, *found)
'''


def _script(tmp_path, prebuilt: bool) -> str:
  (tmp_path / "toy.py").write_text(TOY)
  (tmp_path / "toy_occupancy.py").write_text(TOY_OCCUPANCY)
  env = {**os.environ, "MJX_FLIPPER_CACHE": str(tmp_path / "cache"),
         "PYTHONPATH": f"{tmp_path}{os.pathsep}{ROOT}"}
  res = subprocess.run([sys.executable, "-c", SCRIPT, "1" if prebuilt else "0"],
                       capture_output=True, text=True, env=env, timeout=600, cwd=tmp_path)
  assert res.returncode == 0, res.stderr[-3000:]
  return "\n".join(line for line in res.stdout.splitlines() if line.startswith(("built", "block", "occupancy")))


def test_a_prebuilt_kernel_is_where_a_gpu_launch_looks_it_up(tmp_path):
  """Each launch's module is built for sm_90 at the block size the launch has on a GPU
  (Warp's 256 when none is given; CPU launches run with 1), as CUBIN and PTX, under the name
  a fresh process's lookup computes; a block size never launched is not built, and a second
  prebuild finds everything cached."""
  before = _script(tmp_path, prebuilt=False)
  assert "block 64 False False" in before and "block 256 False False" in before, before
  first = _script(tmp_path, prebuilt=True)
  assert first.splitlines()[0] == "built 4 cached 0 failed []", first
  after = _script(tmp_path, prebuilt=False).splitlines()
  for bd in (32, 64, 256):
    assert f"block {bd} True True" in after, after
  assert "block 128 False False" in after, after
  # The occupancy query's module, at its own block size only.
  assert "occupancy block 128 True True" in after, after
  for bd in (32, 64, 256):
    assert f"occupancy block {bd} False False" in after, after
  assert _script(tmp_path, prebuilt=True).splitlines()[0] == "built 0 cached 4 failed []"


def test_warp_cache_dir_stays_once_warp_runs(tmp_path):
  """A second `enable_warp_cache` (a second `Worlds` in one process) leaves the directory Warp
  initialised with, version and all: setting it again sent later modules elsewhere."""
  code = textwrap.dedent("""
      from mjx_flipper.io import cache
      first = cache.enable_warp_cache()
      import warp
      warp.init()
      inited = warp.config.kernel_cache_dir
      again = cache.enable_warp_cache()
      print(first, inited, again, warp.config.kernel_cache_dir, sep="\\n")
  """)
  env = {**os.environ, "MJX_FLIPPER_CACHE": str(tmp_path / "c"), "PYTHONPATH": str(ROOT)}
  res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                       timeout=300)
  assert res.returncode == 0, res.stderr[-2000:]
  first, inited, again, now = res.stdout.strip().splitlines()[-4:]
  assert first == str(tmp_path / "c" / "warp")
  assert Path(inited).parent == Path(first).resolve()  # Warp's version below ours.
  assert again == inited == now


@pytest.mark.parametrize("args, words", [
    (["--arch", "37"], ["--arch", "37"]), (["--arch", "sm_x"], ["--arch"]), ([], ["--arch"]),
    (["--arch", "90", "--out", "x"], ["--out"]),
    (["--arch", "90", "--resume=runs/a"], ["--resume"]),
    (["--arch", "90", "--backend", "cpu"], ["--backend"]),
    (["--arch", "90", "--terrain", "nowhere"], ["--terrain", "nowhere"]),
    (["--arch", "52"], ["sm_52", "sm_90"]),
])
def test_prebuild_refuses_bad_flags_in_one_line(run_main, args, words):
  """One line of its own (beside Warp's notice that this machine has no CUDA driver)."""
  rc, out, err = run_main(prebuild.main, *args)
  lines = [line for line in err.strip().splitlines() if not line.startswith("Warp ")]
  assert rc == 2 and len(lines) == 1, err
  assert all(w in lines[0] for w in words), err


@pytest.mark.slow
def test_prebuild_then_a_second_prebuild_builds_nothing(tmp_path):
  """The training program's tick (MJX-Warp on Warp's CPU device) launches MuJoCo Warp's
  modules and the kernels it makes for this model; all are built for sm_90 once, and the
  same command again finds every one cached: the kernels and their names depend on the
  program, not on the process. A user's JAX_PLATFORMS naming a GPU (this machine has none)
  does not reach the tick, which runs on the CPU. Then `benchmarks/profile_step.py
  --prebuild` finds the profile's trained model all built, and builds its 2-iteration
  variant's own."""
  (tmp_path / "tmp").mkdir()
  env = {**os.environ, "MJX_FLIPPER_CACHE": str(tmp_path / "cache"), "PYTHONPATH": str(ROOT),
         "TMPDIR": str(tmp_path / "tmp"), "JAX_PLATFORMS": "cuda"}
  cmd = [sys.executable, "-m", "mjx_flipper.prebuild", "--arch", "90", "--state-spec", "tiny"]
  lines = []
  for _ in range(2):
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=1200, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    lines.append(res.stdout.strip().splitlines()[-1])
  words = lines[0].split()
  assert words[0] == "prebuilt" and int(words[1]) >= 20, lines  # 45 for the mix terrain.
  assert lines[1].startswith("prebuilt 0 ") and f"({words[1]} were cached already)" in lines[1]
  cubins = list((tmp_path / "cache" / "warp").rglob("*.sm90.cubin"))
  assert len(cubins) == int(words[1]), len(cubins)
  assert not list((tmp_path / "tmp").iterdir())  # Its run dir was temporary, and is gone.
  res = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "profile_step.py"),
                        "--physics-impl", "warp", "--only", "2/2", "--prebuild", "90"],
                       capture_output=True, text=True, env=env, timeout=1200, cwd=tmp_path)
  assert res.returncode == 0, res.stderr[-3000:]
  profile = res.stdout.strip().splitlines()[-1].split()
  assert profile[0] == "prebuilt" and int(profile[1]) >= 1, profile
  assert f"({words[1]} were cached already)" in " ".join(profile), (profile, words)
