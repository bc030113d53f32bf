"""The one error a user fixes: bad input, or an output place a command may not use.

Library code raises `InputError` with one line that names what to fix (a flag, a field of
config.json, a file); a Python caller catches it as any exception. Only a command turns it
into that line on stderr and exit status 2 (`one_line`, `run`).
"""

from __future__ import annotations

import functools
import sys


class InputError(ValueError):
  """Bad input or an unusable output place; `str(e)` is the line for the user."""


def one_line(main):
  """A command's `main(argv=None)`, with an `InputError` printed as one line and exit 2, and
  so is a path the system refused that no check caught first (a name too long, a file where a
  directory must be, no permission): the user fixes the path, not the program."""
  @functools.wraps(main)
  def command(*args, **kwargs):
    try:
      return main(*args, **kwargs)
    except InputError as e:
      print(f"error: {e}", file=sys.stderr)
      return 2
    except OSError as e:
      if e.filename is None:  # Not a path of the user's: a fault to report in full.
        raise
      print(f"error: cannot use {e.filename}: {e.strerror or e}", file=sys.stderr)
      return 2
  return command


def run(main) -> None:
  """Runs a script's `main()` as a command (`one_line`) and exits with its status."""
  sys.exit(one_line(main)())
