# The suite's entry points. Each target bootstraps the environment first (scripts/setup_env.sh is
# idempotent: a few seconds when nothing changed).
SHELL := /bin/bash
ENV := source scripts/env.sh &&
PYTEST_ARGS ?=

.PHONY: setup test test-unit test-ros demo bench clean

setup:
	@bash scripts/setup_env.sh

test: setup
	@$(ENV) python -m pytest $(PYTEST_ARGS)

test-unit: setup
	@$(ENV) python -m pytest -m "not ros" $(PYTEST_ARGS)

test-ros: setup
	@$(ENV) python -m pytest -m ros $(PYTEST_ARGS)

clean:
	rm -rf build install log .stamps
