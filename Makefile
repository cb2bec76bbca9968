# koopman-quad. On a fresh clone: `make reproduce` and `make test` do all the set-up.
SHELL := /bin/bash
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# Fixed thread counts keep float reductions, and so artifacts, byte-identical across runs.
export OMP_NUM_THREADS ?= 2
export MKL_NUM_THREADS ?= 2
export PYTHONHASHSEED := 0
ARGS ?=
# Experiments `make reproduce` runs (conf/experiment/*.yaml), each into artifacts/<name>/.
EXPERIMENTS ?= paper improved
# The experiment a per-stage target (`make identify ARGS=...`) works on.
EXPERIMENT ?= improved

.PHONY: lofo reproduce test test-slow bench inspect verify clean-artifacts simulate lift identify design evaluate report stress

$(STAMP): requirements.lock pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check -r requirements.lock
	$(PY) -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation -e .
	@touch $@

test: $(STAMP)
	$(PY) -m pytest -m "not slow"

test-slow: $(STAMP)
	$(PY) -m pytest -m slow

reproduce: $(STAMP)
	@set -e; for e in $(EXPERIMENTS); do \
	  echo "== experiment $$e -> artifacts/$$e"; \
	  $(PY) -m stages.reproduce experiment=$$e artifacts_dir=artifacts/$$e $(ARGS); \
	done
	$(PY) -m stages.report $(addprefix artifacts/,$(EXPERIMENTS)) --out artifacts/report.md

simulate lift identify design evaluate stress: $(STAMP)
	$(PY) -m stages.$@ experiment=$(EXPERIMENT) artifacts_dir=artifacts/$(EXPERIMENT) $(ARGS)

bench: $(STAMP)
	$(PY) -m pip install -q --disable-pip-version-check -r requirements.lock -r requirements-bench.lock
	@mkdir -p bench/results
	$(PY) bench/bench_simulate.py --out bench/results/simulate.json
	$(PY) bench/bench_identify.py --out bench/results/identify.json
	$(PY) bench/bench_mpc.py --out bench/results/mpc.json

inspect: $(STAMP)
	$(PY) -m pipeline.inspect $(or $(FILE),artifacts/$(EXPERIMENT))

verify: $(STAMP)
	$(PY) -m pipeline.inspect --verify $(or $(FILE),artifacts/$(EXPERIMENT))

clean-artifacts:
	find artifacts -mindepth 1 -maxdepth 1 ! -name README.md -exec rm -rf {} +

# Leave one family out (README, "Leave one family out"): after `make reproduce` (reads its flights).
lofo: $(STAMP)
	$(PY) -m stages.lofo experiment=$(EXPERIMENT) artifacts_dir=artifacts/$(EXPERIMENT) $(ARGS)
