# Two entry points: `make run` (the study, quick preset) and `make test` (see its tiers below).
# Each creates .venv with the pinned dependencies when it is missing.
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.installed

.PHONY: run test test-long test-all bench stlpy-env stlpy-core-env clean-venv

$(STAMP): requirements.lock pyproject.toml
	test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install -q --upgrade pip
	$(VENV)/bin/python -m pip install -q -r requirements.lock
	$(VENV)/bin/python -m pip install -q --no-deps --no-build-isolation -e .
	touch $(STAMP)

run: $(STAMP)
	$(VENV)/bin/study run

# Test tiers (markers in pyproject.toml): `make test` is the default tier (a few minutes);
# `make test TIER=e2e` (or slow, crash, ray, fuzz, or an expression) runs one other tier;
# `make test-long` runs every tier the default leaves out; `make test-all` runs everything.
# The order is random (pytest-randomly, seed in the header); PYTEST_ARGS passes more options:
# `make test PYTEST_ARGS=--randomly-seed=N` repeats an order, `PYTEST_ARGS='-p no:randomly'` keeps file order.
LONG_TIERS := slow or e2e or crash or ray or fuzz
PYTEST_ARGS ?=

test: $(STAMP)
	$(VENV)/bin/python -m pytest -q $(if $(TIER),-m '$(TIER)') $(PYTEST_ARGS)

test-long: $(STAMP)
	$(VENV)/bin/python -m pytest -q -m '$(LONG_TIERS)' $(PYTEST_ARGS)

test-all: $(STAMP)
	$(VENV)/bin/python -m pytest -q -m '' $(PYTEST_ARGS)

bench: $(STAMP)
	$(VENV)/bin/python benchmarks/bench_robustness.py

# stlpy 0.3.0 and its solvers in an environment of their own, for
# `python -m benchmarks.bench_scenarios --stlpy` (pins: benchmarks/scenarios/stlpy-requirements.txt).
STLPY_VENV := .venv-stlpy

stlpy-env: $(STLPY_VENV)/.installed

$(STLPY_VENV)/.installed: benchmarks/scenarios/stlpy-requirements.txt
	test -x $(STLPY_VENV)/bin/python || $(PYTHON) -m venv $(STLPY_VENV)
	$(STLPY_VENV)/bin/python -m pip install -q --upgrade pip
	$(STLPY_VENV)/bin/python -m pip install -q -r benchmarks/scenarios/stlpy-requirements.txt
	touch $@

# stlpy 0.3.0 without solvers (pins: benchmarks/scenarios/stlpy-core-requirements.txt): all that
# tests/benchmarks/test_scenarios.py's stlpy robustness cases need; .ci/run builds it (a minute).
STLPY_CORE_VENV := .venv-stlpy-core

stlpy-core-env: $(STLPY_CORE_VENV)/.installed

$(STLPY_CORE_VENV)/.installed: benchmarks/scenarios/stlpy-core-requirements.txt
	test -x $(STLPY_CORE_VENV)/bin/python || $(PYTHON) -m venv $(STLPY_CORE_VENV)
	$(STLPY_CORE_VENV)/bin/python -m pip install -q -r benchmarks/scenarios/stlpy-core-requirements.txt
	touch $@

clean-venv:
	rm -rf $(VENV)
