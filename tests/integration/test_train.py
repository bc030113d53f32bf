"""Batched training: per-env stairs, the CLI's outputs, exact resume, bad input."""

import csv
import dataclasses
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_flipper import agents, train
from mjx_flipper.agents import tabular
from mjx_flipper.core import randomize, spec, task
from mjx_flipper.training import checkpoint, cpu_backend, policy_files, runs

TINY = dict(state=spec.TINY, schedule="mixed")


def test_envs_in_a_batch_have_different_stairs_and_reset_gets_a_new_one():
  cfg = task.EnvConfig(**TINY)
  backend = cpu_backend.CpuBackend(cfg, 4, threads=2)
  carry = backend.init(jax.random.PRNGKey(3))
  rises = np.asarray(carry.env.stair.rise)
  assert len(set(np.round(rises, 4))) == 4
  boxes = [m.geom_pos[backend.ids.box_geoms] for m in backend.models]
  assert not np.allclose(boxes[0], boxes[1])
  carry, _ = backend.run(carry, 25)  # 2.5 s: every robot has reached its first step edge.
  sensordata, _ = backend.physics(carry.env)
  ranges = sensordata[:, backend.ids.rangefinder_adr]
  assert len({tuple(np.round(r, 3)) for r in ranges}) == 4  # Each env sees its own stair.
  # Force env 0 to end its episode: a time limit in the past.
  env = carry.env._replace(episode_time=carry.env.episode_time.at[0].set(1e6))
  before = float(env.stair.rise[0])
  carry, episodes = backend.run(cpu_backend.Carry(carry.train, env), 1)
  assert bool(episodes.done[0, 0])
  assert float(carry.env.stair.rise[0]) != before
  m = backend.models[0]
  np.testing.assert_allclose(m.geom_pos[backend.ids.box_geoms][1, 2] + 1.5,
                             2 * float(carry.env.stair.rise[0]), atol=1e-5)


def test_q_table_changes_only_at_visited_states():
  cfg = task.EnvConfig(**TINY)
  backend = cpu_backend.CpuBackend(cfg, 4, threads=2)
  carry = backend.init(jax.random.PRNGKey(0))
  visited = set()
  for _ in range(60):
    visited |= {(int(s), int(a)) for s, a in zip(carry.env.state, carry.env.action)}
    carry, _ = backend.run(carry, 1)
  changed = {tuple(ix) for ix in np.argwhere(np.asarray(carry.train.agent.q) != 0)}
  assert changed and changed <= visited
  assert int(carry.train.counters.decisions) > 0


def _run(*args):
  return subprocess.run([sys.executable, "-m", "mjx_flipper.train", "--state-spec", "tiny",
                         "--no-progress", "--backend", "cpu", "--num-envs", "3", *args],
                        capture_output=True, text=True, timeout=600)


def test_short_training_run_writes_every_output(tmp_path):
  out = tmp_path / "run"
  # A checkpoint every episode: the last chunk saves, and the end of the run must not again.
  res = _run("--episodes", "4", "--schedule", "mixed", "--checkpoint-every", "1",
             "--out", str(out))
  assert res.returncode == 0, res.stderr
  assert "Q-table 1,296 states x 25 actions" in res.stdout
  assert "done:" in res.stdout and "env-steps/s" in res.stdout
  for name in ("config.json", "episodes.csv", "learning_curve.png"):
    assert (out / name).is_file()
  rows = list(csv.DictReader((out / "episodes.csv").open()))
  assert len(rows) >= 4 and set(rows[0]) == set(runs.CSV_FIELDS)
  q, st = policy_files.load_q_table(out)
  assert st == spec.TINY and q.shape == (1296, 25) and np.any(q != 0)


@pytest.mark.slow
def test_kill_and_resume_equals_an_uninterrupted_run(tmp_path):
  straight, split = tmp_path / "straight", tmp_path / "split"
  assert _run("--steps", "120", "--seed", "7", "--out", str(straight)).returncode == 0
  assert _run("--steps", "60", "--seed", "7", "--out", str(split)).returncode == 0
  res = _run("--steps", "120", "--resume", str(split))
  assert res.returncode == 0, res.stderr
  a, b = checkpoint.restore(straight)[0], checkpoint.restore(split)[0]
  np.testing.assert_array_equal(np.asarray(a.agent.q), np.asarray(b.agent.q))
  np.testing.assert_array_equal(np.asarray(a.key), np.asarray(b.key))
  assert [int(x) for x in a.counters] == [int(x) for x in b.counters]
  assert (straight / "episodes.csv").read_text() == (split / "episodes.csv").read_text()


# A plug-in that terminates its own process while its third checkpoint is being written:
# orbax has started the write (asynchronously) and not finished it. SIGTERM's default action:
# no handler runs, nothing is flushed.
SIGTERM_IN_A_SAVE = """
import os, signal
import orbax.checkpoint as ocp
_save, _calls = ocp.CheckpointManager.save, []
def save(self, step, *args, **kwargs):
  started = _save(self, step, *args, **kwargs)
  _calls.append(step)
  if len(_calls) == 3:
    os.kill(os.getpid(), signal.SIGTERM)
  return started
ocp.CheckpointManager.save = save
"""


@pytest.mark.slow
def test_a_sigterm_during_a_checkpoint_save_resumes_bit_identically(tmp_path):
  import os
  import signal
  from pathlib import Path
  (tmp_path / "sigterm_in_a_save.py").write_text(SIGTERM_IN_A_SAVE)
  straight, cut = tmp_path / "straight", tmp_path / "cut"
  # The held-out probe too: its log must be cut back to the checkpoint as episodes.csv is.
  common = ("--episodes", "8", "--seed", "7", "--checkpoint-every", "1", "--heldout-every", "2",
            "--heldout-stairs", "1", "--heldout-share", "1")
  assert _run(*common, "--out", str(straight)).returncode == 0
  root = Path(__file__).resolve().parents[2]
  env = {**os.environ, "MJX_FLIPPER_PLUGINS": "sigterm_in_a_save",
         "PYTHONPATH": os.pathsep.join([str(tmp_path), str(root)])}
  res = subprocess.run([sys.executable, "-m", "mjx_flipper.train", "--state-spec", "tiny",
                        "--no-progress", "--backend", "cpu", "--num-envs", "3", *common,
                        "--out", str(cut)], capture_output=True, text=True, timeout=600,
                       env=env)
  assert res.returncode == -signal.SIGTERM, res.stderr[-1500:]
  res = _run("--episodes", "8", "--resume", str(cut))
  assert res.returncode == 0, res.stderr[-1500:]
  a, b = checkpoint.restore(straight)[0], checkpoint.restore(cut)[0]
  np.testing.assert_array_equal(np.asarray(a.agent.q), np.asarray(b.agent.q))
  np.testing.assert_array_equal(np.asarray(a.key), np.asarray(b.key))
  assert [int(x) for x in a.counters] == [int(x) for x in b.counters]
  assert (straight / "episodes.csv").read_text() == (cut / "episodes.csv").read_text()
  probe = lambda run: [r.rsplit(",", 1)[0] for r in (run / "heldout.csv").read_text().splitlines()]
  assert len(probe(straight)) > 2 and probe(cut) == probe(straight)  # Wall times aside.


@pytest.mark.parametrize("args, message", [
    (["--num-envs", "0"], "positive integer"),
    (["--schedule", "weekly"], "invalid choice"),
    (["--out", "{tmp}/a-file/run"], "cannot create output dir"),
    (["--resume", "{tmp}/no-such-run"], "no such run directory"),
    (["--resume", "{tmp}/empty-dir"], "no config.json"),
    (["--transfer-rate", "0.3"], "needs --init-from"),
    (["--process-id", "1"], "--coordinator"),
    (["--heldout-every", "-5"], "0 or more"),
    (["--heldout-share", "1.5"], "must be in [0.0, 1.0]"),
    (["--backend", "cpu", "--physics-impl", "warp", "--out", "{tmp}/r"], "mjx backend"),
    (["--seed", "100000000000000000000000"], "seed must be"),
    (["--num-envs", "100000000"], "at most"),
    (["--coordinator", "not a host", "--num-processes", "2", "--process-id", "0"], "HOST:PORT"),
    # Flags that would do nothing, and counts no machine finishes.
    (["--heldout-every", "0", "--heldout-stairs", "3"], "needs --heldout-every above 0"),
    (["--backend", "cpu", "--devices", "2", "--out", "{tmp}/r"], "--devices shards"),
    (["--back", "cpu"], "unrecognized arguments"),  # No abbreviations.
    (["--heldout-stairs", "3000000"], "at most 1000"),
])
def test_bad_flags_give_one_line_and_exit_2(args, message, tmp_path, run_main):
  from mjx_flipper import train
  (tmp_path / "a-file").write_text("not a dir")
  (tmp_path / "empty-dir").mkdir()
  rc, _, err = run_main(train.main, *(a.format(tmp=tmp_path) for a in args))
  assert rc == 2, err
  lines = [line for line in err.splitlines() if line.strip()]
  assert len(lines) == 1 and message in lines[0], err
  assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file", "empty-dir"]  # Nothing made.
  assert list((tmp_path / "empty-dir").iterdir()) == []


def test_a_plain_resume_keeps_the_learning_curves_settings(tmp_path, run_main):
  from mjx_flipper import train
  out = tmp_path / "run"
  common = ("--backend", "cpu", "--state-spec", "tiny", "--terrain", "steps", "--num-envs", "2",
            "--no-progress")
  rc, _, err = run_main(train.main, *common, "--episodes", "2", "--heldout-every", "2",
                        "--heldout-stairs", "1", "--heldout-share", "1", "--out", out)
  assert rc == 0, err
  rc, _, err = run_main(train.main, "--resume", out, "--episodes", "4", "--no-progress")
  assert rc == 0, err
  rows = (out / "heldout.csv").read_text().splitlines()[1:]
  # Every 2 episodes on 1 stair per cell, as started (the defaults are 200 and 8): a row
  # from each call.
  assert len(rows) == 2, rows
  assert {r.split(",")[2] for r in rows} == {"1"}


@pytest.mark.slow
def test_resume_refuses_another_configuration(tmp_path):
  out = tmp_path / "run"
  assert _run("--steps", "5", "--out", str(out)).returncode == 0
  before = sorted(p.name for p in (out / "checkpoints").iterdir())
  res = subprocess.run([sys.executable, "-m", "mjx_flipper.train", "--backend", "cpu",
                        "--num-envs", "5", "--steps", "10", "--resume", str(out)],
                       capture_output=True, text=True, timeout=120)
  assert res.returncode == 2 and "num_envs 3, not 5" in res.stderr
  assert sorted(p.name for p in (out / "checkpoints").iterdir()) == before  # Nothing lost.


@pytest.mark.slow
def test_both_backends_learn_tables_of_the_same_spec():
  from mjx_flipper.training import mjx_backend
  cfg = task.EnvConfig(**TINY)
  tables = {}
  for name, backend in (("cpu", cpu_backend.CpuBackend(cfg, 4, threads=2)),
                        ("mjx", mjx_backend.MjxBackend(cfg, 4))):
    carry = backend.init(jax.random.PRNGKey(0))
    carry, _ = backend.run(carry, 60)
    q = np.asarray(carry.train.agent.q)
    assert int(carry.train.counters.decisions) >= 10, name
    assert np.count_nonzero(np.any(q != 0, axis=1)) >= 3, name  # Several states visited.
    tables[name] = q
  assert tables["cpu"].shape == tables["mjx"].shape == (spec.TINY.n_states, spec.N_ACTIONS)
  # One spec, one robot: the states each backend met overlap (the flat approach to the first
  # riser reads alike in both), and no value leaves the reward's range, |Q| <= max|r| / (1 - g).
  visited = {k: set(np.flatnonzero(np.any(q != 0, axis=1)).tolist()) for k, q in tables.items()}
  assert visited["cpu"] & visited["mjx"], visited
  for q in tables.values():
    assert np.all(np.isfinite(q)) and np.abs(q).max() <= 50.05 / (1 - agents.make().config.gamma)


def test_skipping_sensors_on_inner_substeps_reads_what_every_substep_sensing_reads():
  import copy

  import mujoco
  cfg = task.EnvConfig(**TINY)
  backend = cpu_backend.CpuBackend(cfg, 2, threads=1)
  carry = backend.init(jax.random.PRNGKey(1))
  carry, _ = backend.run(carry, 10)  # On the move, near the first step.
  m, d = backend.models[0], backend.datas[0]
  m_ref, d_ref = copy.copy(m), copy.copy(d)
  sensordata, _ = backend.physics(carry.env)
  d_ref.ctrl[:] = d.ctrl
  mujoco.mj_step(m_ref, d_ref, nstep=cfg.substeps)
  np.testing.assert_allclose(sensordata[0], d_ref.sensordata, rtol=1e-6, atol=1e-6)
  assert not m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_SENSOR


@pytest.mark.slow
def test_mjx_physics_reads_the_same_sensors_as_stepping_with_sensors_on():

  from mjx_flipper.physics import mjx_worlds
  from mjx_flipper.training import mjx_backend
  cfg = task.EnvConfig(**TINY)
  backend = mjx_backend.MjxBackend(cfg, 1)
  worlds = backend.worlds
  carry = backend.init(jax.random.PRNGKey(2))
  ctrl = worlds.ctrl(carry.env)
  got = jax.jit(worlds.step)(carry.geom_pos, carry.data, ctrl)
  model, in_axes = randomize.stair_model(worlds.mx, carry.geom_pos)
  every = lambda m, d, c: mjx_worlds.step_tick(m, d.replace(ctrl=c), cfg.substeps, True,
                                               worlds.surfacevel)
  want = jax.jit(jax.vmap(every, in_axes=(in_axes, 0, 0)))(model, carry.data, ctrl)
  assert float(jnp.abs(got.sensordata).max()) > 0
  np.testing.assert_allclose(got.qpos, want.qpos, atol=1e-5)
  far = lambda x: np.minimum(np.asarray(x), 100.0)  # MJX misses read ~1e12, not exactly -1.
  np.testing.assert_allclose(far(got.sensordata), far(want.sensordata), rtol=1e-5, atol=1e-5)


@dataclasses.dataclass(frozen=True)
class _WeaklyTypedAgent(tabular.QLearning):
  """The paper's agent with a count in its state that starts weakly typed (a Python float)
  and comes out of each tick strongly typed: a plug-in agent's easy mistake."""

  def init(self, key, n_states, n_actions):
    return super().init(key, n_states, n_actions), jnp.asarray(0.0)

  def act(self, state, *args, **kw):
    return super().act(state[0], *args, **kw)

  def learn(self, state, *args, **kw):
    return super().learn(state[0], *args, **kw), state[1] + jnp.float32(1)

  def table(self, state):
    return state[0].q

  def with_table(self, state, q):
    return state[0]._replace(q=q), state[1]


@pytest.mark.slow
@pytest.mark.parametrize("agent", ["paper", "weakly typed"])
def test_runs_trace_the_tick_once_and_compile_once(agent, monkeypatch):
  """`init` then two `run`s trace the tick once (the type check of the first run is the
  trace the run then uses: under cProfile on dev, 1.7 s of tracing where two took 3.6 s) and
  compile the run once; an agent whose state changes type in a tick costs a second trace,
  never a second compile."""
  from mjx_flipper.training import mjx_backend
  traced, tick = [], mjx_backend.MjxBackend._tick
  # On the class, as the method is: each lookup a new bound method, which scan's trace
  # cache does not keep.
  monkeypatch.setattr(mjx_backend.MjxBackend, "_tick",
                      lambda self, *a: traced.append(1) or tick(self, *a))
  backend = mjx_backend.MjxBackend(task.EnvConfig(state=spec.TINY), 2, impl="jax", agent=(
      agents.make() if agent == "paper" else _WeaklyTypedAgent()))
  carry = backend.init(jax.random.PRNGKey(0))
  for _ in range(2):
    carry, _ = backend.run(carry, 2)
  assert backend._run._cache_size() == 1
  assert len(traced) == (1 if agent == "paper" else 2), len(traced)
  assert int(carry.train.counters.ticks) == 4


COUNT_INIT_COMPILES = """
import logging, jax
from mjx_flipper.training import mjx_backend
from mjx_flipper.core import spec, task
backend = mjx_backend.MjxBackend(task.EnvConfig(state=spec.TINY), 2, impl="jax")
messages = []
handler = logging.Handler()
handler.emit = lambda record: messages.append(record.getMessage())
logging.getLogger("jax").addHandler(handler)
with jax.log_compiles():
  backend.init(jax.random.PRNGKey(0))
print(sum(m.startswith("Compiling ") for m in messages))
"""


def test_a_fresh_carry_is_one_program_not_one_compile_per_op(tmp_path):
  """`init` (sampling stairs, start states, the agent's table) runs as one jitted program: op
  by op it compiled 242 programs on a fresh process (5 s of a bare start on 2 cores), each
  below the persistent cache's threshold. In a subprocess: this process has compiled ops."""
  import os
  env = dict(os.environ, MJX_FLIPPER_CACHE=str(tmp_path / "cache"))
  res = subprocess.run([sys.executable, "-c", COUNT_INIT_COMPILES], capture_output=True,
                       text=True, timeout=600, env=env)
  assert res.returncode == 0, res.stderr[-2000:]
  assert int(res.stdout.split()[-1]) <= 12, res.stdout  # 8: the program and a few setup ops.


@pytest.mark.slow
def test_a_second_run_reuses_the_per_user_compile_cache(tmp_path):
  import os
  import time
  cache = tmp_path / "cache"
  env = dict(os.environ, MJX_FLIPPER_CACHE=str(cache))
  args = [sys.executable, "-m", "mjx_flipper.train", "--backend", "mjx", "--state-spec", "tiny",
          "--num-envs", "2", "--steps", "5", "--no-progress"]
  walls, files = [], []
  for k in range(2):
    start = time.perf_counter()
    res = subprocess.run([*args, "--out", str(tmp_path / f"run{k}")], capture_output=True,
                         text=True, timeout=900, env=env)
    walls.append(time.perf_counter() - start)
    assert res.returncode == 0, res.stderr[-1500:]
    files.append(sorted(p.name for p in (cache / "jax").iterdir()))
  assert files[0], "the first run wrote no compiled programs to the cache"
  assert files[1] == files[0]  # The second compiled nothing new: every program was a hit.
  assert walls[1] < walls[0]


@pytest.mark.parametrize("under", ["", "sub"])
def test_a_cache_dir_that_is_a_file_is_one_line(tmp_path, monkeypatch, under):
  from mjx_flipper.io import cache, errors
  (tmp_path / "f").write_text("not a dir")
  monkeypatch.setenv(cache.ENV, str(tmp_path / "f" / under))
  with pytest.raises(errors.InputError, match="is a file, not a directory"):
    cache.cache_dir()
  monkeypatch.setenv(cache.ENV, str(tmp_path / "d" / "sub"))
  assert cache.cache_dir() == tmp_path / "d" / "sub"  # A dir yet to be made is fine.
