"""Smoothness of a run: the pseudo angular velocity of eqs. 8-10."""

from __future__ import annotations

import numpy as np

OMEGA_FLOOR = 0.1  # deg/s; samples at or below are "not moving" and left out (eq. 8).


def pseudo_angular_velocity(roll, pitch, dt: float = 0.1):
  """Eq. 8: omega_t = sqrt(droll^2 + dpitch^2) / dt for series sampled every dt s.

  Args:
    roll, pitch: (n,) attitude series in degrees.
  Returns:
    (n - 1,) omega in deg/s (unfiltered).
  """
  return np.hypot(np.diff(roll), np.diff(pitch)) / dt


def filtered(omega):
  """The samples that enter E and V: omega > 0.1 deg/s."""
  omega = np.asarray(omega)
  return omega[omega > OMEGA_FLOOR]


def expectation(omega) -> float:
  """Eq. 9: E(Omega), the mean of the filtered samples (nan if none)."""
  w = filtered(omega)
  return float(w.mean()) if w.size else float("nan")


def variance(omega) -> float:
  """Eq. 10: V(Omega) = E[(Omega - E(Omega))^2] over the filtered samples (nan if none)."""
  w = filtered(omega)
  return float(((w - w.mean()) ** 2).mean()) if w.size else float("nan")
