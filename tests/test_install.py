"""The package installed the way a user installs it: non-editable, away from the source checkout.

A copy of the working tree's package (pyproject.toml, README.md, enac_jax/) is installed with
``pip install --no-deps --no-build-isolation --no-index --target TMP`` (offline, built by the
setuptools that requirements.lock pins into .venv; .venv itself is not touched). Then, from an
empty folder with ``PYTHONPATH=TMP``, the installed ``enac-jax`` script runs
``eval --config quick --controller ctc``: the model and the config must come from inside the
installed package, not from the checkout (whose editable install .venv also holds).

The eval's compiled programs go to the suite's persistent XLA cache (tests/conftest.py), so a
second CI run loads them instead of compiling them again.
"""
import json
import math
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from procenv import cache_vars

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ["compare", "gpu", "paper", "quick", "walk"]
# what the installed package finds: itself, its model and configs, no benchmarks/
# and `enac-jax bench` (which needs benchmarks/ of a source checkout) through the installed CLI,
# in the same process: its return code and what it printed on stderr
PROBE = ("import contextlib, io, json, enac_jax, enac_jax.config as c, enac_jax.cli as cli\n"
         "err = io.StringIO()\n"
         "with contextlib.redirect_stderr(err): rc = cli.main(['bench'])\n"
         "print(json.dumps(dict(file=enac_jax.__file__, cli=cli.__file__, "
         "model=str(c.resolve_path(c.load('quick').model.path)), configs=c.config_names(), "
         "bench=c.checkout_path('benchmarks/throughput.py'), bench_rc=rc, bench_err=err.getvalue())))")


def _env(target: Path) -> dict:
    e = {k: v for k, v in os.environ.items() if not k.startswith(("PIP_", "ENAC_JAX_"))
         and k not in ("PYTHONPATH", "PYTHONHOME", "PYTHONUSERBASE", "PYTHONSTARTUP")
         and not k.startswith("JAX_PERSISTENT_CACHE") and k != "JAX_COMPILATION_CACHE_DIR"}
    e.update(PYTHONPATH=str(target), PYTHONDONTWRITEBYTECODE="1", PIP_DISABLE_PIP_VERSION_CHECK="1")
    e.update(cache_vars())    # the suite's persistent compile cache, for the subprocess
    return e


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    base = tmp_path_factory.mktemp("install")
    src, target = base / "src", base / "target"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    shutil.copytree(ROOT / "enac_jax", src / "enac_jax",
                    ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps",
                        "--no-build-isolation", "--no-index", "--no-compile", "--target",
                        str(target), str(src)],
                       cwd=base, env=_env(target), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, ("pip install failed (is .venv on requirements.lock? "
                               "make .venv/.installed)\n" + r.stderr[-3000:])
    print(f"install: {time.perf_counter() - t0:.1f} s")
    return target


def test_installed_files(installed):
    pkg = installed / "enac_jax"
    for rel in ("models/mexone/scene.xml", "models/mexone/mexone.xml"):
        assert (pkg / rel).is_file(), rel
    assert sorted(p.stem for p in (pkg / "configs").glob("*.yaml")) == CONFIGS
    assert (installed / "bin" / "enac-jax").is_file()
    assert not (installed / "benchmarks").exists() and not (installed / "tests").exists()


def test_eval_ctc_from_empty_folder(installed, tmp_path):
    cwd = tmp_path / "empty"
    cwd.mkdir()
    env = _env(installed)
    probe = subprocess.run([sys.executable, "-c", PROBE], cwd=cwd, env=env, capture_output=True,
                           text=True, timeout=120)
    assert probe.returncode == 0, probe.stderr[-3000:]
    got = json.loads(probe.stdout.strip().splitlines()[-1])
    # the installed copy, not the checkout's (the .venv's editable finder must not win)
    assert Path(got["file"]) == installed / "enac_jax" / "__init__.py", got
    assert Path(got["cli"]) == installed / "enac_jax" / "cli.py", got
    assert Path(got["model"]) == installed / "enac_jax" / "models" / "mexone" / "scene.xml", got
    assert got["configs"] == CONFIGS and got["bench"] is None, got

    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, str(installed / "bin" / "enac-jax"), "eval", "--config",
                        "quick", "--controller", "ctc"], cwd=cwd, env=env, capture_output=True,
                       text=True, timeout=900)
    print(f"eval --controller ctc: {time.perf_counter() - t0:.1f} s")
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads(r.stdout)               # stdout is exactly one JSON object
    assert isinstance(s, dict) and "zmp_rms_mm" in s, s
    nums = [v for v in s.values() if isinstance(v, (int, float)) and not isinstance(v, bool)]
    assert nums and all(math.isfinite(v) for v in nums), s
    assert 0.0 < s["zmp_rms_mm"] < 1e3, s
    assert sorted(p.name for p in cwd.iterdir()) == []      # eval without --out writes nothing

    # bench needs benchmarks/ of a source checkout: one line, exit 2 (run by PROBE)
    lines = [l for l in got["bench_err"].strip().splitlines() if not l.startswith("Failed to import")]
    assert got["bench_rc"] == 2 and len(lines) == 1 and "benchmarks" in lines[0], got["bench_err"]
    assert sorted(p.name for p in cwd.iterdir()) == []
