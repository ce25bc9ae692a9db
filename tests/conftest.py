"""Shared test set-up: a persistent XLA compilation cache, so the MJX programs that several test
modules compile with the same shapes are built once per CI run (CPU compiles take tens of
seconds)."""
import os
from pathlib import Path

import jax

_CACHE = Path(os.environ.get("ENAC_JAX_TEST_CACHE", Path(__file__).resolve().parent.parent
                             / ".pytest_cache" / "jax_cache"))
_CACHE.mkdir(parents=True, exist_ok=True)
jax.config.update("jax_compilation_cache_dir", str(_CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
