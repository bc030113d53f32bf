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
