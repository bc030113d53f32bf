import os
from pathlib import Path

import jax

import mjx_flipper  # noqa: F401  Sets the XLA CPU flag before JAX starts.

# MJX compiles slowly on CPU: keep compiled programs between test processes and runs.
jax.config.update("jax_compilation_cache_dir",
                  os.environ.get("JAX_CACHE_DIR", str(Path(__file__).parents[1] / ".jax_cache")))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
