# Each target bootstraps what it needs (apt packages + .venv); a second run is fast.
SHELL := /bin/bash
PY := .venv/bin/python
PYTEST_ARGS ?=

.PHONY: setup demo test test-fast bench lint format

setup:
	@bash scripts/bootstrap.sh

demo: setup
	@$(PY) -m workbench.demo

test: setup
	@$(PY) -m pytest $(PYTEST_ARGS)

test-fast: setup
	@$(PY) -m pytest -m "not slow" $(PYTEST_ARGS)

bench: setup
	@for b in benchmarks/[!_]*.py; do case $$b in *export_int8*) echo "== $$b: needs a policy and a held-out store or a work directory (see its docstring); skipped"; continue;; esac; echo "== $$b"; $(PY) $$b || exit 1; done

lint: setup
	@$(PY) -m ruff check gaudp workbench tests benchmarks scripts && $(PY) -m ruff format --check gaudp workbench tests benchmarks scripts

format: setup
	@$(PY) -m ruff format gaudp workbench tests benchmarks scripts
