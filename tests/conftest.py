"""Shared test set-up: a persistent XLA compilation cache, so the MJX programs that several test
modules compile with the same shapes are built once per CI run (CPU compiles take tens of
seconds)."""
import os
from pathlib import Path

# XLA's CPU compile is single-threaded and most of the suite's time. Two settings cut it:
# - XLA's older elemental emitters instead of its MLIR fusion emitters: the σ = 0 trace program
#   of the quick config compiles in 30 s of CPU instead of 54 s and runs as fast (0.21 s per
#   333-step rollout either way; its return agrees to 1e-6 relative);
# - LLVM at -O0 without its expensive passes: the small-run update program compiles in 10 s
#   instead of 16 s at -O1 (~40 s at XLA's default), a 333-step quick rollout runs in 0.20 s
#   instead of 0.12 s, and the whole suite took 385 s instead of 446 s (one 2-core machine,
#   2026-12-23). The JAX implementation's trajectories agree with -O1's (qpos within 1e-6);
#   MJX's Warp backend's do not, so test_warp.py runs it in a child at -O1.
# No fast-math, so the floating-point semantics are the default ones (2-core machine,
# jax 0.10.2). Set before JAX starts its backend; the CLI subprocesses and the distributed
# workers of the tests inherit it, so they share the cached programs.
os.environ["XLA_FLAGS"] = " ".join(filter(None, [
    os.environ.get("XLA_FLAGS", ""), "--xla_cpu_use_fusion_emitters=false",
    "--xla_backend_optimization_level=0", "--xla_llvm_disable_expensive_passes=true"]))

import jax  # noqa: E402
import pytest  # noqa: E402

_CACHE = Path(os.environ.get("ENAC_JAX_TEST_CACHE", Path(__file__).resolve().parent.parent
                             / ".pytest_cache" / "jax_cache"))
_CACHE.mkdir(parents=True, exist_ok=True)
jax.config.update("jax_compilation_cache_dir", str(_CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


@pytest.fixture
def cli_error(capsys, tmp_path, monkeypatch):
    """``cli_error(*argv) -> line``: ``enac-jax argv`` run in-process from ``tmp_path`` must fail
    with one line ``enac-jax: error: …`` on stderr and exit status 2, and write nothing there."""
    from enac_jax import cli
    monkeypatch.chdir(tmp_path)

    def run(*argv):
        before = sorted(p.name for p in tmp_path.iterdir())
        rc = cli.main(list(argv))
        err = capsys.readouterr().err
        lines = [l for l in err.strip().splitlines() if not l.startswith("Failed to import")]
        assert rc == 2, (argv, err)
        assert len(lines) == 1 and lines[0].startswith("enac-jax: error:"), (argv, err)
        assert sorted(p.name for p in tmp_path.iterdir()) == before, argv
        return lines[0]
    return run


@pytest.fixture(scope="session")
def quick_trainer():
    """The quick config's Trainer, one per suite: its σ = 0 / CTC evaluation program (record=True,
    n=1) is the one eval, train()'s traces, render and several test modules run, and a second
    Trainer of the same config would trace it again (the compile itself is a cache hit)."""
    from enac_jax import config
    from enac_jax.run.trainer import Trainer
    return Trainer(config.load("quick"))


_EARLY: list = []      # the modules whose child processes pytest_collection_finish started


def pytest_collection_finish(session):
    """Start the child processes of the collected modules that have one to start early
    (``start_early()``: test_warp.py's Warp episode, the suite's slowest single test), so that
    they run on the second core beside the modules before them."""
    for item in session.items:
        mod = getattr(item, "module", None)
        if mod is not None and mod not in _EARLY and hasattr(mod, "start_early"):
            _EARLY.append(mod)
            mod.start_early()


def pytest_sessionfinish(session):
    for mod in _EARLY:
        mod.stop_early()
