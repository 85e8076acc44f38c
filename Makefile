# phbench — every command a user or CI runs. BUDGET picks configs/budget/<BUDGET>.yaml (to
# train: default the experiment's own budget, else smoke; to report: the one the scores hold).
SHELL := /bin/bash
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
BUDGET ?=
export MUJOCO_GL ?= egl

.PHONY: install test smoke bench gpu-check lint table1 table2 table3 ablations figures tables-from-records scores study pilot paired learning-check clean

# torch is installed first and pinned, so no multi-GB CUDA build is pulled in as a dependency.
$(BIN)/.installed: pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[dev]'
	touch $@

install: $(BIN)/.installed

# The suite on TEST_WORKERS processes (pytest-xdist), each test file on one worker so that a
# module's fixtures (e.g. one smoke run of each method class) are built once; one torch thread each.
TEST_WORKERS ?= 2
test: install
	$(BIN)/pytest -q -x -n $(TEST_WORKERS) --dist loadfile tests --benchmark-disable

smoke: install
	$(BIN)/phbench-train method=r2dreamer env.task=walker_walk budget=smoke experiment_name=smoke

bench: install
	$(BIN)/pytest tests/bench --benchmark-only --benchmark-autosave --benchmark-columns=min,median,mean,rounds

# The GPU path (reproduce/gpu_check.py): per method, eager vs compiled (phbench.compiled) update
# time, peak memory and compile time at size12m, 16x64, 16-mixed, then a short real run with
# records. Fails at once, in one line, on a host without CUDA; DEVICE=cpu runs the same code on
# CPU at the tiny size. ARGS: more options, e.g. ARGS="--methods r2dreamer --updates 50".
DEVICE ?= cuda
gpu-check: install
	$(BIN)/python reproduce/gpu_check.py --device $(DEVICE) $(ARGS)

lint: install
	$(BIN)/ruff check src baselines reproduce tests
	$(BIN)/ruff format --check src baselines reproduce tests

# Paper artefacts: train the experiment's sweep at BUDGET (complete runs are skipped, preempted
# ones resume), export the complete runs' compact scores to results/scores/<experiment_name>/
# <budget>/, and build results/tables|figures/<experiment_name>/<budget>/ from those scores.
# LAUNCHER=basic (local jobs, ARGS="--jobs N" at a time)|submitit_local|submitit_slurm|slurm;
# ARGS: more script options or Hydra overrides, e.g. ARGS="--seeds 0,1" or
# ARGS="hydra.launcher.partition=gpu".
# THREADS: torch intra-op threads per training job (docs/protocol.md §1); raise it on a large
# idle CPU host.
LAUNCHER ?= basic
ARGS ?=
THREADS ?= 1
EXPERIMENT ?=
REPRODUCE = OMP_NUM_THREADS=$(THREADS) $(BIN)/python reproduce/$(1).py $(if $(BUDGET),--budget $(BUDGET)) \
  $(if $(EXPERIMENT),--experiment $(EXPERIMENT)) --threads $(THREADS) $(2) $(ARGS)

table1: install
	$(call REPRODUCE,table1,--launcher $(LAUNCHER))

table2: install
	$(call REPRODUCE,table2,--launcher $(LAUNCHER))

table3: install
	$(call REPRODUCE,table3,--launcher $(LAUNCHER))

ablations: install
	$(call REPRODUCE,ablations,--launcher $(LAUNCHER))

figures: install
	$(call REPRODUCE,figures,--launcher $(LAUNCHER))

# Every table and figure again, no training: complete runs under results/runs/ are exported to
# compact scores first, then everything is built from results/scores/ (on a fresh clone: from
# the committed scores alone). EXPERIMENT= limits it to one experiment; without any scores or
# runs (or of the BUDGET asked for) it fails naming what it looked for and writes nothing.
# Then README.md's copies of tables (<!-- table: ... --> blocks) are refreshed from the files.
tables-from-records: install
	$(BIN)/python reproduce/report.py $(if $(EXPERIMENT),--experiment $(EXPERIMENT)) \
	  $(if $(BUDGET),--budget $(BUDGET)) $(ARGS)
	if [ -z "$(EXPERIMENT)" ] && [ -d results/scores/stage2_paired ]; then \
	  $(BIN)/python reproduce/paired.py --report; fi
	$(BIN)/python reproduce/readme_tables.py

# Compact scores of every complete run of results/runs/$(EXPERIMENT) (the files to commit).
scores: install
	$(BIN)/python reproduce/scores.py results/runs/$(or $(EXPERIMENT),cpu_study)

# The cpu-budget study (configs/experiment/cpu_study.yaml): trains what is missing, STUDY_JOBS
# runs at a time with THREADS torch threads each (complete runs skipped, interrupted ones
# resumed first, then task by task and seed by seed; each run's compact scores go to
# results/scores/cpu_study/cpu/ as it completes), then
# writes every table and figure of the study to results/tables|figures/cpu_study/cpu/ and
# refreshes the README's copies of them. Detached: nohup make study > study.log 2>&1 &
STUDY_JOBS ?= 2
study: install
	$(BIN)/python reproduce/study.py --experiment cpu_study --jobs $(STUDY_JOBS) \
	  --threads $(THREADS) $(ARGS)
	$(BIN)/python reproduce/readme_tables.py

# The second-task pilot (configs/experiment/cpu_pilot.yaml): one R2-Dreamer seed on each
# candidate task at budget=cpu, the same way as `make study`, then
# results/tables/cpu_pilot/cpu/pilot.csv: each task's final return as a multiple of a random
# policy's; the largest multiple, if at least 2, names the task that joins cpu_study.
# Beside a running study: make pilot STUDY_JOBS=1
pilot: install
	$(BIN)/python reproduce/pilot.py --jobs $(STUDY_JOBS) --threads $(THREADS) $(ARGS)

# The paired stage-2 experiment (configs/experiment/stage2_paired.yaml, docs/metrics.md §14):
# PH-Dreamer parents to their kept stage-2 pair, six stage-2 forks of each, paired evaluations
# and the action-gradient check, STUDY_JOBS jobs of THREADS threads at a time (a parent's forks
# and evaluations before the next parent; done jobs are skipped, so the same command resumes);
# each job's compact records go to results/scores/stage2_paired/cpu/ as it ends, then the tables
# and figures. ARGS: e.g. ARGS="--parents 0,1" or ARGS="--status". Detached:
#   setsid nohup make paired > paired.log 2>&1 &
paired: install
	$(BIN)/python reproduce/paired.py --jobs $(STUDY_JOBS) --threads $(THREADS) $(ARGS)

# Does each method learn at all on a small budget? Trains every comparison method on
# LEARNING_TASK (walker_stand) at budget=cpu (complete runs are skipped, interrupted ones resume), measures
# each complete run's final checkpoint into its run folder (reproduce/diagnose.py --no-export: the
# policy's mean vs samples and whether its world model knows what actions do; measured runs are
# skipped) and prints final returns beside those of a random and a zero-action policy.
LEARNING_METHODS ?= r2dreamer dreamerv3 dreamer_infonce dreamer_pro hrssm ph_dreamer
LEARNING_EXPERIMENT ?= cpu_check
LEARNING_TASK ?= walker_stand
learning-check: install
	for method in $(LEARNING_METHODS); do \
	  OMP_NUM_THREADS=$(THREADS) $(BIN)/phbench-train method=$$method env.task=$(LEARNING_TASK) \
	    budget=cpu torch_threads=$(THREADS) experiment_name=$(LEARNING_EXPERIMENT) || exit 1; \
	done
	$(BIN)/python reproduce/diagnose.py --all --no-export results/runs/$(LEARNING_EXPERIMENT)
	$(BIN)/python reproduce/learning_check.py --runs results/runs/$(LEARNING_EXPERIMENT) \
	  --task $(LEARNING_TASK)

clean:
	rm -rf $(VENV) .pytest_cache .benchmarks
