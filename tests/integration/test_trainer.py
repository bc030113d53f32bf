"""The host loop apart from the CLI (`trainer.fit`): it stops where asked and hands every
chunk's finished episodes to its callback."""

import dataclasses

import jax
import numpy as np
import pytest

from mjx_flipper.core import spec, task
from mjx_flipper.io import errors
from mjx_flipper.training import cpu_backend, trainer


def _backend(n=4):
  cfg = dataclasses.replace(task.EnvConfig(state=spec.TINY), episode_time=2.0)
  return cpu_backend.CpuBackend(cfg, n, threads=2)


def test_fit_runs_to_the_episode_target_and_reports_every_chunk():
  backend = _backend()
  seen = []
  carry, progress = trainer.fit(backend, backend.init(jax.random.PRNGKey(0)), episodes=6,
                                on_chunk=lambda c, eps, p: seen.append((int(eps.done.sum()), p)),
                                chunk=10)
  assert progress.episodes >= 6 and progress.episodes == int(carry.train.counters.episodes)
  assert sum(k for k, _ in seen) == progress.episodes
  assert [p.run_ticks for _, p in seen] == [10 * (i + 1) for i in range(len(seen))]
  assert seen[-1][1].episodes == progress.episodes and progress.ticks == 10 * len(seen)


def test_fit_stops_at_a_tick_target_or_when_asked():
  backend = _backend(2)
  carry, progress = trainer.fit(backend, backend.init(jax.random.PRNGKey(0)), steps=25, chunk=10)
  assert progress.ticks == 25 and progress.run_ticks == 25  # The last chunk is cut to fit.
  calls = []
  carry, again = trainer.fit(backend, carry, steps=1000, chunk=5,
                             stop=lambda: len(calls) >= 2,
                             on_chunk=lambda c, e, p: calls.append(p))
  assert again.run_ticks == 10 and again.ticks == 35
  with pytest.raises(ValueError, match="exactly one"):
    trainer.fit(backend, carry)
  np.testing.assert_array_equal(np.asarray(carry.train.agent.q).shape, (1296, 25))


def test_a_recorded_run_starts_resumes_and_refuses_another_runs_dir(tmp_path):
  """`training_run` from Python, as the experiments call it: the run dir train writes, a
  resume that goes on from the checkpoint, and a dir already holding a run refused."""
  from mjx_flipper.training import checkpoint, run_config, runs, training_run
  options = training_run.Options(steps=20, checkpoint_every=1, heldout_every=0, threads=2,
                                 progress=False)
  config = training_run.new_config(backend="cpu", state_spec="tiny", num_envs=2, seed=3,
                                   schedule="mixed", epsilon=0.1, options=options)
  out = tmp_path / "run"
  first = training_run.start(out, config, options)
  assert first.out == out and not first.interrupted
  assert sorted(p.name for p in out.iterdir()) == [
      "checkpoints", "config.json", "episodes.csv", "learning_curve.png"]
  saved = run_config.read_config(out)
  assert saved["agent"]["config"]["epsilon"] == 0.1 and saved["num_envs"] == 2
  assert checkpoint.latest_step(out) == 20
  again = training_run.resume(out, dataclasses.replace(options, steps=30))
  assert checkpoint.latest_step(out) == 30 and again.episodes >= first.episodes
  rows = (out / "episodes.csv").read_text().splitlines()
  assert rows[0] == ",".join(runs.CSV_FIELDS) and len(rows) == again.episodes + 1
  before = (out / "config.json").read_text()
  with pytest.raises(errors.InputError, match="already holds a run"):
    training_run.start(out, config, options)
  assert (out / "config.json").read_text() == before
  with pytest.raises(errors.InputError, match="unknown variant 'epsilom'"):
    training_run.new_config(backend="cpu", epsilom=0.1)
