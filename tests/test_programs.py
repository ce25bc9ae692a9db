"""Exported programs on disk (enac_jax.run.programs): written once, loaded by a later process
instead of traced, the same results bit for bit, replaced when torn, and never used for what
cannot be exported. The update here is a small one of the same form as the Trainer's
``(state, condition) -> (state, metrics)``; the Trainer's own update runs through the same path
in the suite (tests/test_train.py), and tests/test_distributed.py checks it against the jitted
update on four devices (which do not export)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from enac_jax.run import programs


@struct.dataclass
class State:
    x: jax.Array
    n: jax.Array


def _update(ts, params):
    x = jnp.tanh(ts.x @ params["w"]) + params["b"]
    return ts.replace(x=x, n=ts.n + 1), {"norm": jnp.linalg.norm(x), "n": ts.n}


def _inputs(seed=0, d=5):
    r = np.random.default_rng(seed)
    ts = State(x=jnp.asarray(r.normal(size=(3, d)), jnp.float32), n=jnp.zeros((), jnp.int32))
    params = {"w": jnp.asarray(r.normal(size=(d, d)), jnp.float32),
              "b": jnp.asarray(r.normal(size=(d,)), jnp.float32)}
    return ts, params


@pytest.fixture
def root(tmp_path, monkeypatch):
    monkeypatch.setattr(programs, "folder", lambda: tmp_path / "programs")
    monkeypatch.setattr(programs, "_LOADED", {})
    monkeypatch.setattr(programs, "_FAILED", set())
    return tmp_path / "programs"


def _same(a, b):
    la, ta = jax.tree_util.tree_flatten(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    return ta == tb and all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb))


def test_export_write_load_replace(root):
    jitted = jax.jit(_update)
    sh = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    ts, params = _inputs()
    run = programs.update_program(jitted, "u", ("key",), "model", ts, params, sh)
    files = sorted(p.name for p in root.iterdir())
    assert len(files) == 2 and {f.split(".")[1] for f in files} == {"json", "stablehlo"}
    ref = jitted(ts, params)
    out = run(ts, params)
    assert _same(out, ref) and isinstance(out[0], State)
    out2 = run(*(out[0], params))                 # the output state goes back in
    assert _same(out2, jitted(ref[0], params))
    blob = next(root.glob("*.stablehlo"))
    first = blob.read_bytes()

    # a later process: loaded from the file (not exported again), the same results
    programs._LOADED.clear()
    mtime = blob.stat().st_mtime_ns
    run = programs.update_program(jitted, "u", ("key",), "model", ts, params, sh)
    assert blob.stat().st_mtime_ns == mtime and _same(run(ts, params), ref)
    ts2, p2 = _inputs(seed=1)                     # other values, same program
    assert _same(run(ts2, p2), jitted(ts2, p2))

    # a torn file is exported again and replaced
    programs._LOADED.clear()
    blob.write_bytes(first[: len(first) // 2])
    run = programs.update_program(jitted, "u", ("key",), "model", ts, params, sh)
    assert _same(run(ts, params), ref) and len(blob.read_bytes()) > len(first) // 2
    programs._LOADED.clear()                      # and the new file loads
    mtime = blob.stat().st_mtime_ns
    run = programs.update_program(jitted, "u", ("key",), "model", ts, params, sh)
    assert blob.stat().st_mtime_ns == mtime and _same(run(ts, params), ref)


def test_digest_names_what_the_program_depends_on(root):
    ts, params = _inputs()
    leaves = jax.tree_util.tree_leaves((ts, params))
    d = programs.digest("u", ("key",), "model", leaves)
    assert d == programs.digest("u", ("key",), "model", leaves)
    assert d != programs.digest("v", ("key",), "model", leaves)
    assert d != programs.digest("u", ("other",), "model", leaves)
    assert d != programs.digest("u", ("key",), "another model", leaves)
    wide = jax.tree_util.tree_leaves(_inputs(d=6))
    assert d != programs.digest("u", ("key",), "model", wide)
    as64 = [np.asarray(x, np.float64) if x.dtype == np.float32 else x for x in leaves]
    with jax.enable_x64(True):
        assert d != programs.digest("u", ("key",), "model", as64)


def test_what_cannot_be_exported_runs_jitted(root, tmp_path, monkeypatch):
    sh = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    ts, params = _inputs()

    def host(ts, params):         # a host callback: export refuses it
        y = jax.pure_callback(lambda a: np.asarray(a) * 2, jax.ShapeDtypeStruct(ts.x.shape, ts.x.dtype), ts.x)
        return ts.replace(x=y), {"n": ts.n}
    assert programs.update_program(jax.jit(host), "h", ("key",), "m", ts, params, sh) is None
    assert not root.exists() or not any(root.iterdir())
    monkeypatch.setattr(programs, "folder", lambda: None)      # compilation cache off
    assert programs.update_program(jax.jit(_update), "u", ("key",), "m", ts, params, sh) is None


def test_compiler_options_reach_the_exported_program(root):
    """The XLA options of the Trainer's programs (``train.xla_triton_gemm``) are the options of
    the exported program's compile too: an unknown one fails there, the config's own is one that
    this jaxlib knows and gives the same results on this backend."""
    from enac_jax.config import load
    from enac_jax.run.trainer import compiler_options
    sh = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    ts, params = _inputs()
    assert compiler_options(load("quick")) is None
    opts = compiler_options(load("quick", ["train.xla_triton_gemm=false"]))
    assert opts == {"xla_gpu_enable_triton_gemm": False}
    ref = jax.jit(_update)(ts, params)
    run = programs.update_program(jax.jit(_update, compiler_options=opts), "u", ("key",),
                                  "model", ts, params, sh, opts, _update)
    assert run is not None
    assert _same(run(ts, params), ref)
    bad = {"xla_no_such_option": True}
    run = programs.update_program(jax.jit(_update), "u", ("other key",), "model", ts, params,
                                  sh, bad, _update)
    with pytest.raises(Exception, match="xla_no_such_option"):
        run(ts, params)
    # a later process loads the program from its file: compiled with the options too
    programs._LOADED.clear()
    n_files = len(list(root.iterdir()))
    run = programs.update_program(jax.jit(_update), "u", ("other key",), "model", ts, params,
                                  sh, bad, _update)
    assert len(list(root.iterdir())) == n_files          # loaded, not exported again
    with pytest.raises(Exception, match="xla_no_such_option"):
        run(ts, params)
    # the options are part of the program's name, and need the unjitted update
    leaves = jax.tree_util.tree_leaves((ts, params))
    assert programs.digest("u", ("k",), "m", leaves) != programs.digest("u", ("k",), "m", leaves,
                                                                          opts)
    with pytest.raises(ValueError, match="fn"):
        programs.update_program(jax.jit(_update), "u", ("k",), "m", ts, params, sh, opts)
