# The suite's entry points. Each target bootstraps the environment first (scripts/setup_env.sh is
# idempotent: a few seconds when nothing changed).
SHELL := /bin/bash
ENV := source scripts/env.sh &&
PYTEST_ARGS ?=

.PHONY: setup test test-unit test-ros demo bench clean
DEMO_ARGS ?=
BENCH_ARGS ?=

setup:
	@bash scripts/setup_env.sh

test: setup
	@$(ENV) python -m pytest $(PYTEST_ARGS)

test-unit: setup
	@$(ENV) python -m pytest -m "not ros" $(PYTEST_ARGS)

test-ros: setup
	@$(ENV) python -m pytest -m ros $(PYTEST_ARGS)

# make demo CELL=my_cell.yaml MODELS=models/my_cell: another cell with its calibrated models
demo: setup
	@$(ENV) python -m dual_arm_scheduler.ros.demo $(if $(CELL),--cell-config $(CELL)) \
		$(if $(MODELS),--predictor-model $(MODELS)/cost_predictor.pt \
		$(if $(wildcard $(MODELS)/allocator.pt),--allocator-model $(MODELS)/allocator.pt)) $(DEMO_ARGS)

# Benchmarks print tables of figures (ratios against baselines measured in the same run); each
# script says what it measured and how to run the full version.
bench: setup
	@$(ENV) set -e; for script in $(sort $(wildcard bench/bench_*.py)); do \
		echo "=== $$script"; python $$script --quick $(BENCH_ARGS); done

clean:
	rm -rf build install log .stamps
