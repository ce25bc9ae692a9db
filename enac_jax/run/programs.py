"""Traced programs kept on disk: a Trainer's update, exported (``jax.export``, StableHLO) into a
folder beside the persistent compilation cache.

The compilation cache skips XLA's compile in a second process of the same config, but not the
tracing and lowering in Python before it: about 10 s for the update of the quick config on a
2-core CPU (the MJX step traced, then batched by vmap over the episodes), most of a warm start.
An exported program is loaded in milliseconds and its compile is then a hit of the compilation
cache, so a warm process starts its first update after the model and the reference gait are
built. Used where the compilation cache is on (the CLI, the benchmarks' ``--cache``, the test
suite) and the Trainer runs on one device of one process; anything that cannot be exported
(the Warp backend's kernels) or loaded runs the jitted program as before.

The file name is a digest of everything the traced program depends on: the config's
program_key (the config less what only the loop reads), the compiled MuJoCo model, the source of
this package, the versions of jax, jaxlib, mujoco and mujoco-mjx, the platform and device kind,
the JAX settings that change tracing (x64, default matmul precision), the XLA compiler options,
and the shapes and dtypes of the inputs. A file is written once (to a temporary name, then renamed); a file that does not
load is replaced.
"""
from __future__ import annotations

import functools
import hashlib
import json
import os
from importlib import metadata
from pathlib import Path

import jax
import numpy as np

_PACKAGE = Path(__file__).resolve().parent.parent
ENABLED = True            # False: every Trainer runs its jitted update (benchmarks' baseline)
_LOADED: dict = {}        # digest -> (jitted call of the flat program, output treedef)
_FAILED: set = set()      # digests whose export failed in this process


def folder() -> Path | None:
    """``<compilation cache dir>-programs``, or None where the compilation cache is off, is not
    a local folder, or the process is one of several (or with ``ENABLED`` false)."""
    if not ENABLED:
        return None
    d = jax.config.jax_compilation_cache_dir
    if not d or not jax.config.jax_enable_compilation_cache or "://" in str(d):
        return None
    if jax.process_count() > 1:
        return None
    p = Path(d)
    return p.with_name(p.name + "-programs")


@functools.lru_cache(maxsize=1)
def _source_digest() -> str:
    h = hashlib.sha256()
    for f in sorted(_PACKAGE.rglob("*.py")):
        h.update(str(f.relative_to(_PACKAGE)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def _versions() -> str:
    out = []
    for name in ("jax", "jaxlib", "mujoco", "mujoco-mjx"):
        try:
            out.append(f"{name}={metadata.version(name)}")
        except metadata.PackageNotFoundError:
            out.append(f"{name}=-")
    return ",".join(out)


def model_digest(mj_model) -> str:
    """sha256 of the compiled MuJoCo model (its binary form, ``mj_saveModel``)."""
    import mujoco
    buf = np.empty(mujoco.mj_sizeModel(mj_model), np.uint8)
    mujoco.mj_saveModel(mj_model, None, buf)
    return hashlib.sha256(buf.tobytes()).hexdigest()


def digest(name: str, key, model: str, leaves, options=None) -> str:
    """The file name of a program: see the module docstring (``options``: the XLA compiler
    options it is compiled with)."""
    dev = jax.devices()[0]
    h = hashlib.sha256()
    for part in (name, repr(key), model, _source_digest(), _versions(), dev.platform,
                 getattr(dev, "device_kind", ""), str(jax.config.jax_enable_x64),
                 str(jax.config.jax_default_matmul_precision),
                 repr(sorted((options or {}).items()))):
        h.update(part.encode())
        h.update(b"\0")
    for x in leaves:
        a = jax.typeof(x)
        h.update(f"{a.shape}{a.dtype}{getattr(a, 'weak_type', False)};".encode())
    return h.hexdigest()[:32]


def update_program(jitted, name: str, key, model: str, ts, params, sharding, options=None,
                   fn=None):
    """``call(ts, params) -> (ts', metrics)`` through the exported form of ``jitted`` (an update
    ``(ts, params) -> (TrainState, dict of metrics)``), loaded from or written to :func:`folder`,
    its inputs placed with ``sharding`` (a fresh state and an update's output then hit one
    compiled program); None where there is no folder or the program cannot be exported (then
    run ``jitted``). ``options``: the XLA compiler options of ``jitted``, which the loaded
    program compiles with too; ``jitted`` has them, so the export traces ``fn``, the same
    function unjitted (JAX takes compiler options on the outermost jit only)."""
    if options and fn is None:
        raise ValueError("update_program: options need fn, the update unjitted (JAX takes "
                         "compiler options on the outermost jit only, so the export traces fn)")
    root = folder()
    if root is None:
        return None
    leaves, in_tree = jax.tree_util.tree_flatten((ts, params))
    d = digest(name, key, model, leaves, options)
    if d in _FAILED:
        return None
    if d not in _LOADED:
        got = (_load(root, d, ts, options)
               or _export(root, d, fn or jitted, leaves, in_tree, ts, options))
        if got is None:
            _FAILED.add(d)
            return None
        _LOADED[d] = got
    call, out_tree = _LOADED[d]

    def run(ts, params):
        lv, tree = jax.tree_util.tree_flatten((ts, params))
        if tree != in_tree:
            return jitted(ts, params)
        try:
            out = call(*jax.device_put(lv, sharding))
        except (TypeError, ValueError):   # inputs of other shapes or dtypes than exported
            return jitted(ts, params)
        return jax.tree_util.tree_unflatten(out_tree, out)
    run.lower = lambda ts, params: call.lower(
        *jax.device_put(jax.tree_util.tree_leaves((ts, params)), sharding))
    return run


def _out_tree(ts, metric_keys):
    return jax.tree_util.tree_structure((ts, dict.fromkeys(metric_keys, 0)))


def _load(root: Path, d: str, ts, options=None):
    from jax import export
    f, meta = root / f"{d}.stablehlo", root / f"{d}.json"
    try:
        exp = export.deserialize(bytearray(f.read_bytes()))
        keys = json.loads(meta.read_text())["metrics"]
    except Exception:                 # none yet, or torn or foreign: export again and replace it
        return None
    return jax.jit(exp.call, compiler_options=options), _out_tree(ts, keys)


def _export(root: Path, d: str, jitted, leaves, in_tree, ts, options=None):
    from jax import export
    seen = {}

    def flat(*lv):
        out = jitted(*jax.tree_util.tree_unflatten(in_tree, lv))
        seen["tree"] = jax.tree_util.tree_structure(out)
        seen["keys"] = sorted(out[1])
        return tuple(jax.tree_util.tree_leaves(out))
    try:
        exp = export.export(jax.jit(flat))(*leaves)
        data = exp.serialize()
    except Exception:                 # e.g. custom calls that export does not take (Warp)
        return None
    if seen["tree"] != _out_tree(ts, seen["keys"]):
        return None
    try:
        root.mkdir(parents=True, exist_ok=True)
        for name, blob in ((f"{d}.json", json.dumps({"metrics": seen["keys"]}).encode()),
                           (f"{d}.stablehlo", bytes(data))):
            tmp = root / f".{name}.{os.getpid()}.tmp"
            tmp.write_bytes(blob)
            os.replace(tmp, root / name)
    except OSError:
        pass                          # read-only cache: use the program, keep nothing
    return jax.jit(exp.call, compiler_options=options), seen["tree"]


__all__ = ["folder", "digest", "model_digest", "update_program"]
