# The newcomer's entry points: `make demo` (the main job) and `make test` (the whole suite).
VENV := .venv
PY := $(VENV)/bin/python

.PHONY: setup demo test lint format up results tasks compose-check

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

# Regenerate every figure in docs/RESULTS.md (long: a few hours on 2 cores; `rndf eval --all`
# without --force resumes an interrupted run).
results: setup
	$(VENV)/bin/rndf report ndf --save docs/results/ndf.json
	$(VENV)/bin/rndf report localize --problems 4 --save docs/results/localize.json
	$(VENV)/bin/rndf eval-grasp --trials 10 --save docs/results/grasp.json
	$(VENV)/bin/rndf eval --all --force --trials 20

# Re-teach the shipped tasks (after the NDF weights or the encoding change); the rack's pair
# energy trains 1000 steps (docs/DESIGN.md "Solver"), the others the service's 300.
tasks: setup
	$(VENV)/bin/rndf teach --demos services/solver/rndf_solver/demos/mug_on_rack --energy-steps 1000 --out services/solver/rndf_solver/tasks
	for t in bowl_on_mug bottle_in_container; do $(VENV)/bin/rndf teach --demos services/solver/rndf_solver/demos/$$t --out services/solver/rndf_solver/tasks || exit 1; done
	$(VENV)/bin/rndf teach --demos services/solver/rndf_solver/demos/bowl_on_mug --upright-role A --out services/solver/rndf_solver/tasks

# docker compose for real on this machine: engine, a Debian base image, every image, up, checks
# from the host, down (about 22 minutes on a first run, 3.5 with the images built; docs/DEPLOY.md)
compose-check: setup
	$(VENV)/bin/rndf compose-check --save docs/results/compose.json
	$(VENV)/bin/rndf compose-check --secure --save docs/results/compose_secure.json
