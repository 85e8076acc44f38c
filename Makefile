# phbench — every command a user or CI runs. BUDGET picks configs/budget/<BUDGET>.yaml.
SHELL := /bin/bash
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
BUDGET ?= smoke
export MUJOCO_GL ?= egl

.PHONY: install test smoke bench lint table1 table2 table3 ablations figures tables-from-records clean

# torch is installed first and pinned, so no multi-GB CUDA build is pulled in as a dependency.
$(BIN)/.installed: pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[dev]'
	touch $@

install: $(BIN)/.installed

test: install
	$(BIN)/pytest -q -x tests --benchmark-disable

smoke: install
	$(BIN)/phbench-train method=r2dreamer env.task=walker_walk budget=smoke experiment_name=smoke

bench: install
	$(BIN)/pytest tests/bench --benchmark-only --benchmark-autosave --benchmark-columns=min,median,mean,rounds

lint: install
	$(BIN)/ruff check src baselines reproduce tests
	$(BIN)/ruff format --check src baselines reproduce tests

clean:
	rm -rf $(VENV) .pytest_cache .benchmarks
