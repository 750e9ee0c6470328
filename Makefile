# clothmocap: one command each for a fresh machine (Python 3.11/3.12, a C compiler, CMake, PyPI).
#   make test   set up .venv + the colcon workspace if needed, then run every test
#   make demo   set up if needed, then run the demo
# Set-up (tools/setup_workspace.sh) is idempotent: on a set-up tree it takes a few seconds.

SHELL := /bin/bash
.SHELLFLAGS := -eo pipefail -c
.DEFAULT_GOAL := help

# Every recipe that runs project code does so in the workspace environment.
ENV := . tools/env.sh &&
PYTEST_ARGS ?=
DEMO ?= clothmocap demo
BAGS_DIR ?= bags

.PHONY: help setup test demo bags bench clean distclean

help:
	@echo 'make setup      create .venv, install requirements.txt, build the workspace (idempotent)'
	@echo 'make test       setup, then pytest over tests/ and src/*/test (PYTEST_ARGS=...)'
	@echo 'make demo       setup, then run the demo ($(DEMO))'
	@echo 'make bags       setup, then generate the synthetic sequences into $(BAGS_DIR)/'
	@echo 'make bench      setup, then run every benchmark in bench/'
	@echo 'make clean      remove build/ install/ log/ (make distclean also removes .venv/)'

setup:
	@bash tools/setup_workspace.sh

test: setup
	@$(ENV) python -m pytest $(PYTEST_ARGS)

demo: setup
	@$(ENV) $(DEMO)

bags: setup
	@$(ENV) clothmocap studio suite $(BAGS_DIR)/ && clothmocap studio suite $(BAGS_DIR)/untuned/ && \
	clothmocap studio suite $(BAGS_DIR)/real/

bench: setup
	@shopt -s nullglob; benches=(bench/*.py); \
	if [ $${#benches[@]} -eq 0 ]; then echo 'bench: no benchmark in bench/'; exit 1; fi; \
	$(ENV) failed=(); for b in "$${benches[@]}"; do echo "== $$b"; \
	  python "$$b" || failed+=("$$b"); done; \
	if [ $${#failed[@]} -gt 0 ]; then echo "bench: failed: $${failed[*]}"; exit 1; fi

clean:
	rm -rf build install log

distclean: clean
	rm -rf .venv
