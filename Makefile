# The newcomer's entry points: `make demo` (the main job) and `make test` (the whole suite).
VENV := .venv
PY := $(VENV)/bin/python

.PHONY: setup demo test lint format up

setup:
	@scripts/setup.sh

demo: setup
	$(VENV)/bin/rndf demo

test: setup
	$(PY) -m pytest

lint: setup
	$(VENV)/bin/ruff check . && $(VENV)/bin/ruff format --check .

format: setup
	$(VENV)/bin/ruff format . && $(VENV)/bin/ruff check --fix .

up: setup
	$(VENV)/bin/rndf up
