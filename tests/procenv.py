"""The environment of the suite's child processes (CLI runs, the Warp episode): this process's,
with tests/conftest.py's persistent XLA cache and its thresholds, and the Warp kernel cache
beside it (where enac_jax.runtime puts it), so that a child loads what this process or an
earlier child compiled instead of compiling it again."""
import os

import jax


def cache_vars() -> dict:
    """The variables that point a child at tests/conftest.py's persistent XLA cache with its
    thresholds (empty where the cache is off)."""
    cache = jax.config.jax_compilation_cache_dir
    if not cache:
        return {}
    return {"JAX_COMPILATION_CACHE_DIR": str(cache),
            "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": str(
                jax.config.jax_persistent_cache_min_compile_time_secs),
            "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": str(
                jax.config.jax_persistent_cache_min_entry_size_bytes)}


def child_env(**extra) -> dict:
    e = dict(os.environ)
    cache = cache_vars()
    e.update(cache)
    if cache:
        e.setdefault("WARP_CACHE_PATH", cache["JAX_COMPILATION_CACHE_DIR"] + "-warp")
    e.update(extra)
    return e
