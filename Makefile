# Quick start:   make train   (runs recipes/edail_fetchpush.py)      make test   (runs the test suite)
# Each target creates .venv and installs the project first (idempotent).
PY        ?= python3
VENV      := .venv
BIN       := $(VENV)/bin
# On machines without an NVIDIA GPU, pin the CPU torch wheel (a plain range pulls a multi-GB CUDA build).
CONSTRAINT := $(shell command -v nvidia-smi >/dev/null 2>&1 || echo "-c .ci/constraints-cpu.txt")
ARGS      ?=

.PHONY: setup train test test-all clean

$(BIN)/.installed: pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q $(CONSTRAINT) -e ".[test,grid,minari]"
	touch $@

setup: $(BIN)/.installed

train: setup
	$(BIN)/python recipes/edail_fetchpush.py $(ARGS)

test: setup
	$(BIN)/python -m pytest -q $(ARGS)

test-all: setup
	$(BIN)/python -m pytest -q -m "slow or not slow" $(ARGS)

clean:
	rm -rf $(VENV) build *.egg-info src/*.egg-info
