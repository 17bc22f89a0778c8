# taichi_swarm: `make evolve` and `make test` work on a machine with only Python 3.11 and make.
PYTHON ?= $(shell command -v python3.11 || command -v python3.12 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
EXPERIMENT ?= quick
RUNS_DIR ?= runs/$(EXPERIMENT)
ARCH ?= cpu

.PHONY: venv test docs golden lint format bench bench-gpu evolve summary crossval scalability behaviour report clean \
	calibrate reproduce homo hetero map-elites hebbian hebbian-retests crazythymio transfer ratios \
	robustness

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

venv: $(STAMP)

# make test: the suite in one worker per core (at most 4), a test file per worker
test: $(STAMP)
	$(BIN)/python -m pytest -q -n auto --maxprocesses 4 --dist loadfile

# make docs: the site (MkDocs, Material, the API from the docstrings) into site/, warnings as
# errors; the config reference is regenerated from the dataclasses first
docs: $(STAMP)
	$(BIN)/python -m taichi_swarm.study.config_reference --out docs/config.md
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --quiet

# make golden: recompute the golden hashes of tests/golden/ (commit a changed hash on its own)
golden: $(STAMP)
	$(BIN)/python tests/golden/make_golden.py

lint: $(STAMP)
	$(BIN)/ruff check taichi_swarm tests examples notebooks
	$(BIN)/ruff format --check taichi_swarm tests examples notebooks

format: $(STAMP)
	$(BIN)/ruff check --fix taichi_swarm tests examples notebooks
	$(BIN)/ruff format taichi_swarm tests examples notebooks

# make bench: the paper's evaluation table, the cost growth over S and N (the kinematic model
# and the paper preset, a 10 000-robot row, memory per robot), peak memory, the cost of
# fast-math off (alternating fresh processes) and each controller's compile time and cost
# (~8 min on 2 cores before growth timed two models; more now); JSON into $(BENCH_DIR).
# BASELINE=DIR (another checkout, e.g. a git worktree of an earlier commit) adds its kernels
# timed against these, alternating processes (BENCH_ARGS=--versus-side-by-side: both at once,
# a core each).
# BENCH_ARGS adds flags (taichi-swarm bench --help).
BENCH_DIR ?= runs/bench
BENCH_ARGS ?=
BASELINE ?=
bench: $(STAMP)
	mkdir -p $(BENCH_DIR)
	$(BIN)/taichi-swarm bench --arch $(ARCH) --suite main growth memory fastmath controllers \
		$(if $(BASELINE),versus --baseline $(BASELINE)) --preset runs/paper.toml \
		--out $(BENCH_DIR)/bench-$(ARCH).json $(BENCH_ARGS)

# make bench-gpu: the same suites on a GPU, with the growth over S up to 15000 swarms, then the
# CPU-against-CUDA agreement (report and test). It needs no virtual environment: without .venv it
# runs python3 on the wheels of .whl/, unpacked once into $(GPU_SITE) (docs/gpu.md).
GPU_ARCH ?= cuda
GPU_SITE ?= /tmp/site
GPU_SWARMS ?= 1 10 100 1000 1500 4500 10000 15000
ifneq ($(wildcard $(BIN)/python),)
GPU_PYTHON ?= $(BIN)/python
else
GPU_PYTHON ?= python3
GPU_ENV ?= PYTHONPATH=$(GPU_SITE):$(CURDIR)
endif
bench-gpu:
	@if [ ! -x $(BIN)/python ] && [ ! -d $(GPU_SITE)/taichi ]; then \
		echo "installing .whl/*.whl into $(GPU_SITE) (docs/gpu.md)"; \
		$(GPU_PYTHON) -m pip install -q --no-index --no-deps --no-compile --target $(GPU_SITE) \
			.whl/*.whl || exit 1; fi
	mkdir -p $(BENCH_DIR)
	$(GPU_ENV) $(GPU_PYTHON) -m taichi_swarm.cli bench --arch $(GPU_ARCH) --suite all \
		--growth-swarms $(GPU_SWARMS) --out $(BENCH_DIR)/bench-$(GPU_ARCH).json $(BENCH_ARGS)
	$(GPU_ENV) TAICHI_SWARM_TEST_GPU=1 $(GPU_PYTHON) -m pytest -q -p no:cacheprovider \
		tests/bench/test_agreement.py

evolve: $(STAMP)
	$(BIN)/taichi-swarm evolve --config runs/$(EXPERIMENT).toml --arch $(ARCH)

summary: $(STAMP)
	$(BIN)/taichi-swarm summary $(RUNS_DIR)

report: $(STAMP)
	$(BIN)/taichi-swarm report $(RUNS_DIR) --html

# make homo / hetero / map-elites: the follow-ups (runs/homo.toml: the PPSN 2024 homogeneous
# baseline, CMA-ES, 10 runs x 100 generations x 30 candidates x median of 3 spawns of 600 s, 20
# robots; runs/hetero.toml: the same in groups [10, 10]; runs/map_elites.toml: MAP-Elites on the
# heterogeneous problem; runs/hebbian.toml: the Hebbian controller on the homo problem); a rerun
# resumes, then the report.
homo hetero map-elites hebbian: $(STAMP)
	name=$(subst -,_,$@); \
	if [ -f runs/$$name/experiment.json ]; then resume=--resume; else resume=; fi; \
	$(BIN)/taichi-swarm evolve --config runs/$$name.toml --arch $(ARCH) $$resume && \
	$(BIN)/taichi-swarm report runs/$$name --html

# make hebbian-retests: the best controllers of runs/hebbian and of its reservoir baseline
# runs/homo in the study's three arenas and with N = 5, 14, 50; the spawn box grows with N
# (3 sqrt(N / 14) m), since the follow-ups' L/10 box cannot hold 20 robots in 10 m nor 50 in 3 m.
hebbian-retests: $(STAMP)
	for name in hebbian homo; do \
		$(BIN)/taichi-swarm crossval runs/$$name --arena 10 30 45 --spawn-box-rule scaled \
			--arch $(ARCH) || exit 1; \
		$(BIN)/taichi-swarm scalability runs/$$name --sizes 5 14 50 --spawn-box-rule scaled \
			--arch $(ARCH) || exit 1; \
	done

# make crazythymio / transfer: the reality-gap experiments (issue 15, docs/model.md "Reality
# gap"): runs/crazythymio_{homo,hetero}.toml (10 robots, 10 m, 20 Hz, the real sensors' noise,
# CMA-ES), runs/transfer_{clean,rugged}.toml (evolved without, and with, sensor noise and robot
# failures); each evolution resumes when rerun, then its robustness re-test.
crazythymio transfer: $(STAMP)
	for name in $(if $(filter crazythymio,$@),crazythymio_homo crazythymio_hetero,transfer_clean transfer_rugged); do \
		if [ -f runs/$$name/experiment.json ]; then resume=--resume; else resume=; fi; \
		$(BIN)/taichi-swarm evolve --config runs/$$name.toml --arch $(ARCH) $$resume || exit 1; \
		$(BIN)/taichi-swarm robustness runs/$$name --config runs/$$name.toml --arch $(ARCH) || exit 1; \
	done

# make ratios EXPERIMENT=hetero: the group-mix x spawn-distance re-test of a two-group experiment;
# make robustness EXPERIMENT=paper: the robustness re-test, with the study's own controllers.
ratios: $(STAMP)
	$(BIN)/taichi-swarm ratios $(RUNS_DIR) --config runs/$(EXPERIMENT).toml --arch $(ARCH)

robustness: $(STAMP)
	$(BIN)/taichi-swarm robustness $(RUNS_DIR) --config runs/$(EXPERIMENT).toml --arch $(ARCH) \
		$(if $(filter paper,$(EXPERIMENT)),--reference $(STUDY_H5:study_evolution.h5=original_best_controllers.json))

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache *.egg-info

crossval scalability behaviour: $(STAMP)
	$(BIN)/taichi-swarm $@ $(RUNS_DIR) --config runs/$(EXPERIMENT).toml --arch $(ARCH)

# make calibrate: fit the drive mechanisms to the study's logged Isaac Gym fitness of its own
# genomes (runs/calibration.toml; ~20 min on 2 cores); a rerun replays the logged evaluations.
STUDY_H5 ?= taichi_swarm/data/study_evolution.h5
calibrate: $(STAMP)
	$(BIN)/taichi-swarm calibrate $(STUDY_H5) --config runs/calibration.toml --out runs/calibration

# make reproduce: the whole study with the calibrated model (runs/paper.toml), then every re-test,
# and the report (evolve writes the summary); the same command resumes an interrupted one.
REPRODUCE ?= paper
reproduce: $(STAMP)
	if [ -f runs/$(REPRODUCE)/experiment.json ]; then resume=--resume; else resume=; fi; \
	$(BIN)/taichi-swarm evolve --config runs/$(REPRODUCE).toml --arch $(ARCH) $$resume
	for step in crossval scalability behaviour; do \
		$(BIN)/taichi-swarm $$step runs/$(REPRODUCE) --config runs/$(REPRODUCE).toml --arch $(ARCH) \
			|| exit 1; done
	$(BIN)/taichi-swarm report runs/$(REPRODUCE) --html
