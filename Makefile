# Quick start: `make fly` (set up + fly env3 on the built-in SITL), `make test` (set up + tests).
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
MISSION ?= missions/env3.yaml

.PHONY: setup fly plan test bench clean

$(BIN)/gcs-planner: pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test,bench]'
	touch $@

setup: $(BIN)/gcs-planner

fly: setup
	$(BIN)/gcs-planner fly --mission $(MISSION) --speedup 10 --report out/fly

plan: setup
	$(BIN)/gcs-planner plan --mission $(MISSION) --out out/plan.json --plot out/plan.png

test: setup
	$(BIN)/python -m pytest -q

bench: setup
	for b in bench/*_bench.py; do $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) out .pytest_cache
