PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: test train gait eval bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[test]"
	touch $(STAMP)

# two pytest workers, whole files per worker (module fixtures share one compiled program):
# XLA's CPU compile of an MJX program uses one core, so a 2-core CI machine compiles two at once
TEST_WORKERS ?= 2

test: $(STAMP)
	$(BIN)/python -m pytest tests -n $(TEST_WORKERS) --dist loadfile $(PYTEST_ARGS)

train: $(STAMP)
	$(BIN)/enac-jax train --config configs/quick.yaml --out runs/quick --overwrite

eval: $(STAMP)
	$(BIN)/enac-jax eval --run runs/quick

gait: $(STAMP)
	$(BIN)/enac-jax gait --config configs/paper.yaml --out runs/gait

bench: $(STAMP)
	$(BIN)/enac-jax bench

clean:
	rm -rf $(VENV) runs
