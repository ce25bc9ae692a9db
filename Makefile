PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: test train gait eval bench clean

# exact versions from requirements.lock (Python 3.11, CPU), then the project itself: --no-deps
# (nothing resolved again) and --no-build-isolation (built by the lock's setuptools, offline);
# redone when the lock or pyproject.toml changes
$(STAMP): requirements.lock pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q -r requirements.lock
	$(BIN)/python -m pip install -q --no-deps --no-build-isolation -e .
	touch $(STAMP)

# one pytest process on purpose: modules reuse each other's compiled MJX programs through the
# persistent cache (tests/conftest.py); two pytest-xdist workers compiled them twice, in parallel,
# and took 1161 s against 946 s serial on the 2-core machine (2026-12-13)
test: $(STAMP)
	$(BIN)/python -m pytest tests $(PYTEST_ARGS)

train: $(STAMP)
	$(BIN)/enac-jax train --config quick --out runs/quick --overwrite

eval: $(STAMP)
	$(BIN)/enac-jax eval --run runs/quick

gait: $(STAMP)
	$(BIN)/enac-jax gait --config paper --out runs/gait

bench: $(STAMP)
	$(BIN)/enac-jax bench

clean:
	rm -rf $(VENV) runs
