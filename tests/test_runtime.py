"""enac_jax.runtime: the CLI's process-wide JAX settings (the compile cache, and Warp's kernel
cache beside it).

Each case runs in a fresh interpreter: XLA_FLAGS and the cache directory are per process."""
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PROBE = ("import json, os, sys, jax; from enac_jax import runtime; "
         "done = runtime.configure(); "
         "print(json.dumps(dict(done=done, flags=os.environ.get('XLA_FLAGS', ''), "
         "cache=jax.config.jax_compilation_cache_dir, warp=os.environ.get('WARP_CACHE_PATH'))))")


def _probe(**env):
    """configure() in a fresh interpreter with these environment variables."""
    e = {k: v for k, v in os.environ.items()
         if k not in ("XLA_FLAGS", "JAX_COMPILATION_CACHE_DIR", "ENAC_JAX_CACHE_DIR",
                      "WARP_CACHE_PATH")}
    e.update(env)
    out = subprocess.run([sys.executable, "-c", PROBE], env=e, cwd=ROOT, capture_output=True,
                         text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def test_cache_dir_and_flags_untouched(tmp_path):
    """XLA_FLAGS are in the persistent cache key and the user's to set: configure() leaves them."""
    r = _probe(ENAC_JAX_CACHE_DIR=str(tmp_path / "c"), XLA_FLAGS="--xla_dump_to=/dev/null")
    assert r["cache"] == str(tmp_path / "c") and (tmp_path / "c").is_dir()
    assert r["flags"] == "--xla_dump_to=/dev/null"
    assert r["done"] == {"cache_dir": str(tmp_path / "c"), "warp_cache_dir": str(tmp_path / "c-warp")}
    assert r["warp"] == str(tmp_path / "c-warp")
    # a Warp kernel cache the user set wins
    r = _probe(ENAC_JAX_CACHE_DIR=str(tmp_path / "c"), WARP_CACHE_PATH=str(tmp_path / "w"))
    assert r["warp"] == str(tmp_path / "w") and r["done"]["warp_cache_dir"] == str(tmp_path / "w")


def test_user_settings_win(tmp_path):
    r = _probe(ENAC_JAX_CACHE_DIR=str(tmp_path / "ours"), JAX_COMPILATION_CACHE_DIR=str(tmp_path / "theirs"),
               XLA_FLAGS="--xla_gpu_autotune_level=4")
    assert r["cache"] == str(tmp_path / "theirs") and not (tmp_path / "ours").exists()
    assert r["flags"] == "--xla_gpu_autotune_level=4"
    assert r["done"] == {"warp_cache_dir": str(tmp_path / "theirs-warp")}


def test_cache_off_and_xdg_default(tmp_path):
    assert _probe(ENAC_JAX_CACHE_DIR="")["cache"] in (None, "")
    r = _probe(XDG_CACHE_HOME=str(tmp_path))
    assert r["cache"] == str(tmp_path / "enac-jax" / "xla")


def test_cache_argument(tmp_path):
    """configure(cache=DIR) uses DIR even over a configured one; cache=False turns the cache off."""
    code = ("import json, sys, jax; from enac_jax import runtime; "
            "jax.config.update('jax_compilation_cache_dir', sys.argv[2]); "
            "arg = False if sys.argv[1] == 'off' else sys.argv[1]; runtime.configure(cache=arg); "
            "import os; print(json.dumps([jax.config.jax_compilation_cache_dir, "
            "jax.config.jax_enable_compilation_cache, os.environ['WARP_CACHE_PATH']]))")
    e = {k: v for k, v in os.environ.items()
         if k not in ("JAX_COMPILATION_CACHE_DIR", "ENAC_JAX_CACHE_DIR", "WARP_CACHE_PATH")}

    def run(arg):
        out = subprocess.run([sys.executable, "-c", code, arg, str(tmp_path / "before")], env=e,
                             cwd=ROOT, capture_output=True, text=True, check=True).stdout
        return json.loads(out.strip().splitlines()[-1])
    assert run(str(tmp_path / "mine"))[:2] == [str(tmp_path / "mine"), True]
    assert (tmp_path / "mine").is_dir()
    off = run("off")
    assert off[1] is False
    # no persistent cache: Warp's kernels compile cold too, in a new directory, removed at exit
    assert off[2] != str(tmp_path / "before-warp") and not Path(off[2]).exists()
