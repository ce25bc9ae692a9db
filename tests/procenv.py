"""The environment of the suite's child processes (CLI runs, the Warp episode): this process's,
with tests/conftest.py's persistent XLA cache and its thresholds, and the Warp kernel cache
beside it (where enac_jax.runtime puts it), so that a child loads what this process or an
earlier child compiled instead of compiling it again."""
import os

import jax


def child_env(**extra) -> dict:
    e = dict(os.environ)
    cache = jax.config.jax_compilation_cache_dir
    if cache:
        e["JAX_COMPILATION_CACHE_DIR"] = str(cache)
        e["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = str(
            jax.config.jax_persistent_cache_min_compile_time_secs)
        e["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = str(
            jax.config.jax_persistent_cache_min_entry_size_bytes)
        e.setdefault("WARP_CACHE_PATH", str(cache) + "-warp")
    e.update(extra)
    return e
