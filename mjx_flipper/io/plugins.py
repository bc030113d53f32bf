"""Plug-in modules: importable names in `$MJX_FLIPPER_PLUGINS` (comma-separated), imported
before a command builds its flags. A module that registers an agent (`agents.register`) or a
terrain family (`terrains.families.register`) makes its name a choice of train, eval, drive
and the experiments, and lets config.json files that name it load.

  MJX_FLIPPER_PLUGINS=my_terrains python -m mjx_flipper.train --terrain my-kerbs ...
"""

from __future__ import annotations

import importlib
import os
from mjx_flipper.io import errors

ENV = "MJX_FLIPPER_PLUGINS"
_loaded: set[str] = set()


def load() -> None:
  """Imports each plug-in once; one that fails is an `errors.InputError` naming it."""
  for name in (x.strip() for x in os.environ.get(ENV, "").split(",")):
    if not name or name in _loaded:
      continue
    try:
      importlib.import_module(name)
    except SystemExit as e:  # A plug-in that exits (even with 0) must not end the command.
      raise errors.InputError(f"${ENV}: {name!r} exited while imported (code {e.code!r})") \
          from None
    except Exception as e:  # noqa: BLE001  Whatever the module raised, the user's line is one.
      raise errors.InputError(f"${ENV}: cannot import {name!r} ({type(e).__name__}: {e})") \
          from None
    _loaded.add(name)
