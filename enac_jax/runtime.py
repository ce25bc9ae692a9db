"""Process-wide JAX settings for the command line (``enac-jax …``), applied before JAX starts.

* A persistent XLA compilation cache, so that a second run of the same config loads its compiled
  programs instead of compiling them again (H100, ``--config gpu``: time to the learning
  target 59 s cold, 16 s warm; RESULTS §5, measured with autotune level 0). Directory:
  ``$ENAC_JAX_CACHE_DIR``, else ``$XDG_CACHE_HOME/enac-jax/xla``, else ``~/.cache/enac-jax/xla``;
  ``ENAC_JAX_CACHE_DIR=""`` turns it off. A cache directory already configured
  (``JAX_COMPILATION_CACHE_DIR``, or ``jax.config`` in the calling process) wins.

* MuJoCo Warp's kernel cache (``sim.impl: warp``; its kernels compile in about 100 s cold) beside
  it, in ``<that directory>-warp`` (``WARP_CACHE_PATH``; one the user set wins); with no
  persistent XLA cache (``cache=False``, the benchmarks' cold times) a fresh, empty directory.

XLA_FLAGS are left as the user set them. ``--xla_gpu_autotune_level=0`` shortens a cold GPU
compile, but measured like for like on one H200 (RESULTS §4) it makes the MJX step ~20 % slower
(full step 2.72 → 2.25 M env-steps/s at batch 16384) and saves only ~4 s of the update's cold
compile (44.5 → 40.8 s to the learning target), so it is not set here. Set it yourself for
short, cold runs. XLA's Triton GEMM fusions are a per-program option of the config instead
(``train.xla_triton_gemm``, off in ``configs/gpu.yaml``: 8 s of a 26 s cold compile, RESULTS §5).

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


def configure(cache: str | os.PathLike | bool | None = None) -> dict:
    """Apply the settings above; returns what was set (for logs and tests).

    cache: None (the CLI), the default directory above; a directory (``benchmarks/learning.py
    --cache``), that one; False (the benchmarks' cold compile times), no persistent cache at all,
    not even one configured earlier in this process (``enac-jax bench`` runs after the CLI's
    own call)."""
    done = {}
    import jax
    if cache is False:
        jax.config.update("jax_enable_compilation_cache", False)
        done["cache_dir"] = None
        done["warp_cache_dir"] = _warp_cache(None)
        return done
    if cache is None and jax.config.jax_compilation_cache_dir:   # the user's (or tests') wins
        done["warp_cache_dir"] = _warp_cache(Path(jax.config.jax_compilation_cache_dir))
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
    done["warp_cache_dir"] = _warp_cache(d)
    return done


def _warp_cache(xla_dir: Path | None) -> str | None:
    """Point MuJoCo Warp's kernel cache at ``<xla_dir>-warp`` (a new temporary directory when
    ``xla_dir`` is None), unless ``WARP_CACHE_PATH`` is set already; Warp reads it when it
    starts, at the first Warp model. Returns the directory in use."""
    if "WARP_CACHE_PATH" not in os.environ:
        if xla_dir is None:          # removed when the process ends: a cold run keeps nothing
            import atexit
            import shutil
            import tempfile
            d = tempfile.mkdtemp(prefix="enac-jax-warp-")
            atexit.register(shutil.rmtree, d, ignore_errors=True)
            os.environ["WARP_CACHE_PATH"] = d
        else:
            os.environ["WARP_CACHE_PATH"] = str(xla_dir.with_name(xla_dir.name + "-warp"))
    return os.environ["WARP_CACHE_PATH"]
