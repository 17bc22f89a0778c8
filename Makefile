# taichi_swarm: `make evolve` and `make test` work on a machine with only Python 3.11 and make.
PYTHON ?= $(shell command -v python3.11 || command -v python3.12 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
EXPERIMENT ?= quick
RUNS_DIR ?= runs/$(EXPERIMENT)
ARCH ?= cpu

.PHONY: venv test lint format bench bench-gpu evolve summary crossval scalability behaviour report clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

venv: $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check taichi_swarm tests
	$(BIN)/ruff format --check taichi_swarm tests

format: $(STAMP)
	$(BIN)/ruff check --fix taichi_swarm tests
	$(BIN)/ruff format taichi_swarm tests

bench: $(STAMP)
	$(BIN)/taichi-swarm bench --arch $(ARCH)

bench-gpu: $(STAMP)
	$(BIN)/taichi-swarm bench --arch cuda

evolve: $(STAMP)
	$(BIN)/taichi-swarm evolve --config runs/$(EXPERIMENT).toml --arch $(ARCH)

summary: $(STAMP)
	$(BIN)/taichi-swarm summary $(RUNS_DIR)

report: $(STAMP)
	$(BIN)/taichi-swarm report $(RUNS_DIR)

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache *.egg-info

crossval scalability behaviour: $(STAMP)
	$(BIN)/taichi-swarm $@ $(RUNS_DIR) --config runs/$(EXPERIMENT).toml --arch $(ARCH)
