"""Process-wide JAX settings for the command line (``enac-jax …``), applied before JAX starts.

* A persistent XLA compilation cache, so that a second run of the same config loads its compiled
  programs instead of compiling them again (H100, ``configs/gpu.yaml``: time to the learning
  target 59 s cold, 16 s warm; RESULTS §5d). Directory: ``$ENAC_JAX_CACHE_DIR``, else
  ``$XDG_CACHE_HOME/enac-jax/xla``, else ``~/.cache/enac-jax/xla``; ``ENAC_JAX_CACHE_DIR=""``
  turns it off. A cache directory already configured (``JAX_COMPILATION_CACHE_DIR``, or
  ``jax.config`` in the calling process) wins.
* ``--xla_gpu_autotune_level=0`` added to ``XLA_FLAGS`` unless the user's flags already name an
  autotune level: GEMM autotuning is a third of the GPU compile of the update program (77 → 54 s)
  and the MJX step's matrices are too small for the choice of kernel to matter (RESULTS §5d).
  Not added where no GPU plugin is installed.

The library itself (``import enac_jax``) changes no global setting; only the CLI calls this.
"""
from __future__ import annotations

import os
from pathlib import Path


def cache_dir() -> Path | None:
    v = os.environ.get("ENAC_JAX_CACHE_DIR")
    if v is not None:
        return Path(v).expanduser() if v.strip() else None
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "enac-jax" / "xla"


def _gpu_plugin() -> bool:
    """A CUDA or ROCm plugin of jaxlib is installed (without starting the backend)."""
    import importlib.util
    return any(importlib.util.find_spec(n) is not None for n in
               ("jax_cuda12_plugin", "jax_cuda13_plugin", "jax_rocm60_plugin", "jax_rocm7_plugin"))


def configure(cache: str | os.PathLike | bool | None = None) -> dict:
    """Apply the settings above; returns what was set (for logs and tests).

    cache: None (the CLI), the default directory above; a directory (``benchmarks/learning.py
    --cache``), that one; False (the benchmarks' cold compile times), no persistent cache at all,
    not even one configured earlier in this process (``enac-jax bench`` runs after the CLI's
    own call).

    The autotune flag is added only where a GPU plugin is installed: XLA_FLAGS are part of the
    persistent cache's key, so a CPU-only process keeps the same key as one that never called this
    (the test suite's in-process programs and its CLI children share compiled programs)."""
    done = {}
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_gpu_autotune_level" not in flags and _gpu_plugin():
        os.environ["XLA_FLAGS"] = (flags + " --xla_gpu_autotune_level=0").strip()
        done["XLA_FLAGS"] = os.environ["XLA_FLAGS"]
    import jax
    if cache is False:
        jax.config.update("jax_enable_compilation_cache", False)
        done["cache_dir"] = None
        return done
    if cache is None and jax.config.jax_compilation_cache_dir:   # the user's (or tests') wins
        return done
    d = cache_dir() if cache is None else Path(cache).expanduser()
    if d is None:
        return done
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError:
        return done                  # read-only home: run without the cache
    jax.config.update("jax_compilation_cache_dir", str(d))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    done["cache_dir"] = str(d)
    return done
