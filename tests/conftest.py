"""Shared test set-up: a persistent XLA compilation cache, so the MJX programs that several test
modules compile with the same shapes are built once per CI run (CPU compiles take tens of
seconds)."""
import os
from pathlib import Path

# XLA's CPU compile is single-threaded and most of the suite's time: LLVM at -O1 without its
# expensive passes compiles the update program in ~30 s instead of ~40 s, and runs it ~5 % slower
# (2-core machine; no fast-math, so the same floating-point results). Set before JAX starts its
# backend; the CLI subprocesses of the tests inherit it, so they share the cached programs.
os.environ["XLA_FLAGS"] = " ".join(filter(None, [
    os.environ.get("XLA_FLAGS", ""), "--xla_backend_optimization_level=1",
    "--xla_llvm_disable_expensive_passes=true"]))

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
