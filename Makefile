# Two commands: `make run` starts the console on the simulated robot, `make test` runs the tests.
# Each sets up what it needs first (a virtualenv in .venv, and Debian packages when missing).
# `make run ARGS="--port 8001 --viser-port 0"` passes flags to `seagrasp serve`.

PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
ARGS ?=
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl

.PHONY: run test setup setup-test system-deps lint bench clean

$(VENV)/.stamp: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e .
	touch $@

$(VENV)/.stamp-test: $(VENV)/.stamp pyproject.toml
	$(PY) -m pip install --quiet -e '.[test]'
	touch $@

$(VENV)/.stamp-bench: $(VENV)/.stamp-test pyproject.toml
	$(PY) -m pip install --quiet -e '.[test,bench]'
	touch $@

setup: system-deps $(VENV)/.stamp
setup-test: system-deps $(VENV)/.stamp-test

# Headless rendering needs EGL with Mesa's software driver.
system-deps:
	@scripts/system-deps.sh

run: setup
	$(VENV)/bin/seagrasp serve $(ARGS)

# The checks run first: they take seconds, the tests minutes.
test: lint
	$(PY) -m pytest -q

# Lint, formatting and types (mypy on server/, as [tool.mypy] in pyproject.toml says).
lint: setup-test
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy

bench: system-deps $(VENV)/.stamp-bench
	for b in bench/*.py; do $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) .pytest_cache
