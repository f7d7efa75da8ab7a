# One entry point for people and CI. Every target creates the virtualenv first if needed.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: demo test test-all lint bench setup

$(BIN)/multical: pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(BIN)/multical

setup: $(BIN)/multical

## demo: simulate a TX90 session, calibrate it, print before/after accuracy
demo: setup
	$(BIN)/multical demo

## lint: ruff (lint + format check) and mypy on the package
lint: setup
	$(BIN)/ruff check multical tests bench
	$(BIN)/ruff format --check multical tests bench
	$(BIN)/mypy

## test: lint, then the default test run (slow tests excluded)
test: lint
	$(BIN)/pytest -m "not slow" -q

## test-all: lint, then every test including the slow statistical ones
test-all: lint
	$(BIN)/pytest -q

## bench: benchmarks against their side-by-side baselines (prints; `bench/run.py --write` updates docs/benchmarks.md)
bench: setup
	$(BIN)/python bench/run.py
