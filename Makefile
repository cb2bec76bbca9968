# koopman-quad. On a fresh clone: `make reproduce` and `make test` do all the set-up.
SHELL := /bin/bash
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# Fixed thread counts keep float reductions, and so artifacts, byte-identical across runs.
export OMP_NUM_THREADS ?= 2
export MKL_NUM_THREADS ?= 2
# numpy's and scipy's OpenBLAS (torch has MKL): one thread. Their products are small and many (a
# re-lifted prediction is thousands of (K, 51) steps); with three experiments on two cores, a
# second BLAS thread mostly waited for a core: evaluate's predictions took 3.6-6.8 CPU s with two
# threads under load 3-4, against 1.0 s with one, for the same bytes.
export OPENBLAS_NUM_THREADS ?= 1
export PYTHONHASHSEED := 0
# Idle OpenMP threads sleep instead of spinning: the experiments run side by side on few cores,
# and spinning threads took the cores from the working ones (-20 % CPU time in identify). The
# thread counts, and so the bytes, are unchanged.
export OMP_WAIT_POLICY ?= PASSIVE
# Memory the stages free is kept and reused instead of being handed back to the kernel and
# faulted in again (page faults of 2 MB huge pages took 2-4 s of system time in lift and simulate
# on this VM, varying from run to run): numpy does not ask for huge pages, and glibc keeps freed
# blocks below 1 GiB in the heap. Numbers and bytes are unchanged; a process keeps the memory it
# has used until it ends.
export NUMPY_MADVISE_HUGEPAGE ?= 0
export MALLOC_MMAP_THRESHOLD_ ?= 1073741824
export MALLOC_TRIM_THRESHOLD_ ?= 4294967296
ARGS ?=
# Experiments `make reproduce` runs (conf/experiment/*.yaml), each into artifacts/<name>/.
EXPERIMENTS ?= paper paper_flying improved helix
# `realistic` (conf/experiment/realistic.yaml, docs/world.md) flies every controller through wind,
# drag, motor lag, latency and sensor noise; its evaluate alone takes minutes on two cores, so it
# runs on request: `make reproduce EXPERIMENTS=realistic`.
# The experiment a per-stage target (`make identify ARGS=...`) works on.
EXPERIMENT ?= improved

.PHONY: docs ladder lofo reproduce test test-slow bench studies inspect verify clean-artifacts clean-cache simulate lift identify design evaluate report stress

$(STAMP): requirements.lock pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check -r requirements.lock
	$(PY) -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation -e .
	@touch $@

# The `sweep` extra (Hydra's joblib and submitit launchers), on top of the main lock.
SWEEP_STAMP := $(VENV)/.sweep-installed
$(SWEEP_STAMP): requirements-sweep.lock $(STAMP)
	$(PY) -m pip install -q --disable-pip-version-check -c requirements.lock -r requirements-sweep.lock
	@touch $@

# The `ingest` extra (ROS 2 bag and PX4 ULog readers), on top of the main lock.
INGEST_STAMP := $(VENV)/.ingest-installed
$(INGEST_STAMP): requirements-ingest.lock $(STAMP)
	$(PY) -m pip install -q --disable-pip-version-check -c requirements.lock -r requirements-ingest.lock
	@touch $@

# The `rotorpy` extra (a second simulator), on top of the main lock and the ingest extra.
ROTORPY_STAMP := $(VENV)/.rotorpy-installed
$(ROTORPY_STAMP): requirements-rotorpy.lock $(INGEST_STAMP)
	$(PY) -m pip install -q --disable-pip-version-check -c requirements.lock -r requirements-rotorpy.lock
	@touch $@
# The `docs` extra (pdoc), on top of the main lock.
DOCS_STAMP := $(VENV)/.docs-installed
$(DOCS_STAMP): requirements-docs.lock $(STAMP)
	$(PY) -m pip install -q --disable-pip-version-check -c requirements.lock -r requirements-docs.lock
	@touch $@

# The API reference (docs/api.md): every module of pipeline/, from its docstrings, offline, into
# DOCS_DIR (ignored by git); open $(DOCS_DIR)/index.html.
DOCS_DIR ?= build/docs
DOCS_MODULES = pipeline $(patsubst pipeline/%.py,pipeline.%,$(filter-out pipeline/__init__.py,$(sort $(wildcard pipeline/*.py))))
docs: $(DOCS_STAMP)
	$(PY) -m pdoc --docformat numpy -o $(DOCS_DIR) $(DOCS_MODULES)
	@echo "API reference -> $(DOCS_DIR)/index.html"

# The suite on TEST_JOBS pytest-xdist workers (one per core; 1 runs it in this process). A test
# file stays on one worker (--dist loadfile), so its module fixtures are built once.
TEST_JOBS ?= 2
test: $(STAMP) $(SWEEP_STAMP) $(INGEST_STAMP) $(ROTORPY_STAMP)
	$(PY) -m pytest -m "not slow" $(if $(filter-out 1,$(TEST_JOBS)),-n $(TEST_JOBS) --dist loadfile)

test-slow: $(STAMP) $(SWEEP_STAMP) $(INGEST_STAMP) $(ROTORPY_STAMP) $(DOCS_STAMP)
	$(PY) -m pytest -m slow

# The experiments run side by side, one child process each, forked by stages.launch after it has
# imported torch, python-control and matplotlib once (each child sets up its own config and thread
# counts, so the bytes do not change; an experiment whose stat stamp says it is up to date is not
# started). The default experiment (EXPERIMENT, the longest chain of stages) keeps the terminal,
# its progress bars and a core's priority; the others run at `nice` BACKGROUND_NICE, their lines
# prefixed with their name.
FOREGROUND := $(if $(filter $(EXPERIMENT),$(EXPERIMENTS)),$(EXPERIMENT),$(lastword $(EXPERIMENTS)))
BACKGROUND_NICE ?= 10
reproduce: $(STAMP)
	@echo "== experiments $(EXPERIMENTS) -> artifacts/<experiment>/, side by side"
	$(PY) -m stages.launch --foreground $(FOREGROUND) --nice $(BACKGROUND_NICE) $(EXPERIMENTS) -- $(ARGS)
	$(PY) -m stages.report $(addprefix artifacts/,$(EXPERIMENTS)) --out artifacts/report.md --readme README.md
	@if [ -f artifacts/improved/evaluate/figures/closed_loop_error.png ]; then \
	  cp artifacts/improved/evaluate/figures/closed_loop_error.png docs/figures/closed_loop_error.png; fi

# The experiments of EXPERIMENTS that have been evaluated (those the combined report can show).
REPORTED = $(foreach e,$(EXPERIMENTS),$(if $(wildcard artifacts/$(e)/evaluate/nrmse.csv),artifacts/$(e)))
# One stage of one experiment, in artifacts/$(EXPERIMENT). The combined report, if there is one, is
# rewritten after it, so it marks the experiments whose evaluation is now out of date.
simulate lift identify design evaluate stress: $(STAMP)
	$(PY) -m stages.$@ experiment=$(EXPERIMENT) artifacts_dir=artifacts/$(EXPERIMENT) $(ARGS)
	@if [ -f artifacts/report.md ]; then $(PY) -m stages.report $(REPORTED) --out artifacts/report.md; fi

bench: $(STAMP)
	$(PY) -m pip install -q --disable-pip-version-check -r requirements.lock -r requirements-bench.lock
	@mkdir -p bench/results
	$(PY) bench/bench_simulate.py --out bench/results/simulate.json
	$(PY) bench/bench_identify.py --out bench/results/identify.json
	$(PY) bench/bench_mpc.py --out bench/results/mpc.json
	$(PY) bench/bench_online.py --out bench/results/online.json
	$(PY) bench/bench_bilinear_mpc.py --out bench/results/bilinear_mpc.json
	$(PY) bench/report.py bench/results/simulate.json bench/results/identify.json bench/results/mpc.json --out docs/performance.md
	$(PY) bench/bench_runner.py --out bench/results/runner.json

# docs/sweeps.md#studies: two sweeps (conf/study/), STUDY_JOBS jobs at a time through joblib, one
# thread each; then each sweep's table and figures (artifacts/sweeps/<study>/summary.md).
STUDY_JOBS ?= 2
studies: $(SWEEP_STAMP)
	OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 $(PY) -m stages.reproduce -m study=noise hydra/launcher=local \
	  hydra.launcher.n_jobs=$(STUDY_JOBS) $(ARGS)
	$(PY) -m stages.summary artifacts/sweeps/noise --against simulate.measurement_noise.level \
	  --by identify --metric nrmse_mean_h150 --metric nrmse_position_h150 --metric hover_success_koopman_lqr \
	  --log simulate.measurement_noise.level --log nrmse_mean_h150 --log nrmse_position_h150
	OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 $(PY) -m stages.reproduce -m study=data hydra/launcher=local \
	  hydra.launcher.n_jobs=$(STUDY_JOBS) $(ARGS)
	$(PY) -m stages.summary artifacts/sweeps/data --against simulate.train.n_per_case \
	  --by simulate.excitation.amplitude --metric nrmse_mean_h150 --metric pbh_min_margin \
	  --log simulate.train.n_per_case --log pbh_min_margin

inspect: $(STAMP)
	$(PY) -m pipeline.inspect $(or $(FILE),artifacts/$(EXPERIMENT))

# Every experiment's tree (or FILE), each checked in full; fails if any one does.
verify: $(STAMP)
	@status=0; for path in $(or $(FILE),$(addprefix artifacts/,$(EXPERIMENTS))); do \
	  $(PY) -m pipeline.inspect --verify $$path || status=$$?; done; exit $$status

clean-artifacts:
	find artifacts -mindepth 1 -maxdepth 1 ! -name README.md -exec rm -rf {} +

# The stage cache (config key cache_dir; docs/reliability.md#caching).
clean-cache:
	rm -rf -- "$${KOOPMAN_QUAD_CACHE:-artifacts/.cache}"

# Leave one family out (docs/stages/evaluate.md#leave-one-family-out): after `make reproduce` (reads its flights).
lofo: $(STAMP)
	$(PY) -m stages.lofo experiment=$(EXPERIMENT) artifacts_dir=artifacts/$(EXPERIMENT) $(ARGS)

# The paper's ladder (docs/paper.md): each rung of conf/ladder/paper.yaml (config overrides on
# experiment=paper) through the five stages into artifacts/ladder/<rung>/, then the table
# artifacts/ladder/ladder.{csv,md}. Overrides for every rung: `make ladder ARGS=evaluate.hover_recovery.n_trials=20`.
ladder: $(STAMP)
	$(PY) -m stages.ladder --out artifacts/ladder -- $(ARGS)
