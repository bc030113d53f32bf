"""What every command line of the project shares: argparse types and one-line errors."""

from __future__ import annotations

import argparse


class Parser(argparse.ArgumentParser):
  def error(self, message):  # One clear line and exit 2, not the whole usage text.
    self.exit(2, f"{self.prog}: error: {message}\n")


def positive_int(text: str) -> int:
  """argparse type: a count (envs, episodes, seeds, frames per second)."""
  try:
    v = int(text)
  except ValueError:
    raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
  if v <= 0:
    raise argparse.ArgumentTypeError(f"expected a positive integer, got {v}")
  return v


def rate(text: str) -> float:
  """argparse type: a transfer rate tau in [0, 1]."""
  try:
    v = float(text)
  except ValueError:
    raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
  if not 0.0 <= v <= 1.0:
    raise argparse.ArgumentTypeError(f"transfer rate must be in [0, 1], got {v}")
  return v


def _number(text: str, lo: float, hi: float, what: str, open_lo: bool = False) -> float:
  try:
    v = float(text)
  except ValueError:
    raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
  if not (lo < v if open_lo else lo <= v) or not v <= hi:
    raise argparse.ArgumentTypeError(f"{what} must be in {'(' if open_lo else '['}{lo}, {hi}], "
                                     f"got {v}")
  return v


def share(text: str) -> float:
  """argparse type: a probability or learning rate in [0, 1]."""
  return _number(text, 0.0, 1.0, "value")


def temperature(text: str) -> float:
  """argparse type: a Boltzmann temperature, > 0."""
  return _number(text, 0.0, 1e6, "temperature", open_lo=True)


def finite(text: str) -> float:
  """argparse type: any finite number."""
  return _number(text, -1e9, 1e9, "value")
