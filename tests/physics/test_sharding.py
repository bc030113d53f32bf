"""Envs sharded over devices (forced CPU devices) and over two processes (jax.distributed)."""

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mjx_flipper.io import cache
from mjx_flipper.training import checkpoint

pytestmark = pytest.mark.slow  # Every test here starts CLIs or long MJX runs.

ROOT = Path(__file__).resolve().parents[2]
CACHE = str(cache.cache_dir() / "jax")

# Bit for bit on physics v3's robot: the plumbing (one global noise draw sliced per device,
# the gathered Q-update, replicated tables) is not the robot's. On physics v4 one world of the
# 8 is 6e-6 m apart after the first tick between 4 devices of 2 worlds and 1 device of 8 (with
# the stairs, noise and actions equal: rounding), and its flipper stances grow that to
# centimetres within a few ticks (measured on dev, 2026-12-23).
SHARDED_VS_UNSHARDED = """
import json, jax, numpy as np
jax.config.update("jax_compilation_cache_dir", %r)
from mjx_flipper import agents
from mjx_flipper.training import mjx_backend
from mjx_flipper.core import robot, spec, task, world

cfg = task.EnvConfig(state=spec.TINY, schedule="mixed",
                     world=world.WorldConfig(robot=robot.RobotConfig()))
out, pop = {}, {}
population = agents.with_population(agents.make(), 2, (0.2, 1.0))
for k in (1, 4):
  b = mjx_backend.MjxBackend(cfg, 8, devices=k)
  c, _ = b.run(b.init(jax.random.PRNGKey(0)), 30)
  out[k] = c
  b = mjx_backend.MjxBackend(cfg, 8, devices=k, agent=population)  # Members over devices.
  c, _ = b.run(b.init(jax.random.PRNGKey(0)), 30)
  pop[k] = np.asarray(population.tables(c.train.agent))
shards = [np.asarray(s.data) for s in out[4].train.agent.q.addressable_shards]
print("RESULT", json.dumps(dict(
    devices=len(jax.devices()), replicas=len(shards),
    replicas_equal=all(np.array_equal(shards[0], s) for s in shards),
    q_equal=bool(np.array_equal(np.asarray(out[1].train.agent.q), np.asarray(out[4].train.agent.q))),
    decisions=[int(out[1].train.counters.decisions), int(out[4].train.counters.decisions)],
    visited=int(np.count_nonzero(np.asarray(out[4].train.agent.q))),
    population_equal=bool(np.array_equal(pop[1], pop[4])),
    members_visited=[int(np.count_nonzero(t)) for t in pop[4]])))
"""


def _env(devices: int) -> dict:
  env = dict(os.environ)
  env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "")
                      + f" --xla_force_host_platform_device_count={devices}").strip()
  return env


def test_sharded_run_equals_unsharded_and_replicas_stay_identical():
  res = subprocess.run([sys.executable, "-c", SHARDED_VS_UNSHARDED % CACHE], env=_env(4),
                       capture_output=True, text=True, timeout=900, cwd=ROOT)
  line = [ln for ln in res.stdout.splitlines() if ln.startswith("RESULT")]
  assert line, res.stderr[-2000:]
  r = json.loads(line[0][7:])
  assert r["devices"] == 4 and r["replicas"] == 4
  assert r["replicas_equal"] and r["q_equal"]
  assert r["decisions"][0] == r["decisions"][1] > 0 and r["visited"] > 0
  # A population of 2 at their own T, its members' worlds split over the 4 devices: the same
  # tables as on one device, and both members learned.
  assert r["population_equal"] and min(r["members_visited"]) > 0


def _train(out, *extra, env=None):
  return subprocess.Popen(
      [sys.executable, "-m", "mjx_flipper.train", "--backend", "mjx", "--state-spec", "tiny",
       "--num-envs", "4", "--steps", "20", "--seed", "3", "--no-progress", "--out", str(out),
       *extra], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)


def test_two_processes_train_together_and_agree_with_one(tmp_path):
  with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
  multi = tmp_path / "multi"
  procs = [_train(multi, "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2",
                  "--process-id", str(i), env=_env(2)) for i in range(2)]
  for p in procs:
    _, err = p.communicate(timeout=900)
    assert p.returncode == 0, err[-2000:]
  # The single-process reference runs afterwards: three compiling processes on two cores
  # can push one of the pair past gloo's 30 s rendezvous.
  single = _train(tmp_path / "single", "--devices", "1")
  _, err = single.communicate(timeout=900)
  assert single.returncode == 0, err[-2000:]
  assert len(list((multi / "checkpoints").iterdir())) == 1  # Written once, not per process.
  q_multi = np.asarray(checkpoint.restore(multi)[0].agent.q)
  q_single = np.asarray(checkpoint.restore(tmp_path / "single")[0].agent.q)
  np.testing.assert_array_equal(q_multi, q_single)
