"""The network policy's inputs and layers, in JAX (training) or NumPy (a robot, C MuJoCo):
one definition, so that an exported network acts exactly as it trained."""

from __future__ import annotations

import jax.numpy as jnp

# Rangefinder readings beyond 2 m (no hit reads +inf) say nothing of the next step to a robot
# about 0.7 m long: they are capped there.
RANGE_CAP = 2.0
# Ranges, roll and pitch, four flippers, the GPS bit, then the gyro's roll and pitch rates.
# Networks exported before the rates were inputs take the first N_FEATURES_NO_RATES.
N_FEATURES_NO_RATES = 12 + 2 + 4 + 1
N_FEATURES = N_FEATURES_NO_RATES + 2


def features(obs, xp=jnp, width: int = N_FEATURES):
  """(..., width) float32 of a `task.Observation`: ranges (m, capped), roll, pitch and the
  flipper angles in units of 90 deg, whether the base moved forward (0/1), and the roll and
  pitch rates in units of 90 deg/s (left out at width N_FEATURES_NO_RATES)."""
  f32 = lambda x: xp.asarray(x, xp.float32)
  ang = lambda x: f32(x)[..., None] / 90.0
  parts = [xp.minimum(f32(obs.ranges), RANGE_CAP), ang(obs.roll), ang(obs.pitch),
           f32(obs.flippers) / 90.0, f32(obs.moved_forward)[..., None]]
  if width == N_FEATURES:
    parts.append(f32(obs.rates) / 90.0)
  elif width != N_FEATURES_NO_RATES:
    raise ValueError(f"a network takes {N_FEATURES} or {N_FEATURES_NO_RATES} features, not {width}")
  return xp.concatenate(parts, -1)


def normalized(x, mean, var, xp=jnp):
  return xp.clip((x - mean) / xp.sqrt(var + 1e-8), -5.0, 5.0)


def forward(layers, x, xp=jnp):
  """The MLP `layers` [(W, b), ...] on `x` (..., F): tanh between layers, linear at the end."""
  for i, (w, b) in enumerate(layers):
    x = x @ w + b
    if i < len(layers) - 1:
      x = xp.tanh(x)
  return x
