# One entry point for people and CI. Every target creates the virtualenv first if needed.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: demo test test-fast test-all lint bench setup serve bench-ingest fuzz

$(BIN)/multical: pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(BIN)/multical

setup: $(BIN)/multical

## demo: simulate a TX90 session, calibrate it, print before/after accuracy
demo: setup
	$(BIN)/multical demo

## lint: ruff (lint + format check) and mypy on the packages (library and service)
lint: setup
	$(BIN)/ruff check multical app tests bench
	$(BIN)/ruff format --check multical app tests bench
	$(BIN)/mypy
	$(BIN)/mypy -p app

## test: lint, then every test (the slow statistical ones included; CI runs this: .ci/run)
test: lint
	$(BIN)/pytest -q

## test-fast: lint, then the tests without the `slow` marker
test-fast: lint
	$(BIN)/pytest -m "not slow" -q

## test-all: the same as test (kept for habit)
test-all: test

## bench: benchmarks against their side-by-side baselines (prints; `bench/run.py --write` updates docs/benchmarks.md)
bench: setup
	$(BIN)/python bench/run.py

## serve: the monitoring service on http://127.0.0.1:8000 (SQLite in ./data unless MULTICAL_DATABASE_URL is set)
serve: setup
	$(BIN)/multical serve

## bench-ingest: gateway ingest through a running uvicorn, SQLite and PostgreSQL (docs/benchmarks.md)
bench-ingest: setup
	$(BIN)/python bench/ingest.py

## fuzz: schemathesis against a live server, SQLite and PostgreSQL, every operation and caller (>= 10 000 cases; docs/reliability.md)
fuzz: setup
	$(BIN)/python bench/fuzz.py
