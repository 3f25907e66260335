# Quick start: `make fly` (set up + fly env3 on the built-in SITL), `make test` (set up + the
# fast tests); `make test-all` runs every tier.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
MISSION ?= missions/env3.yaml

.PHONY: setup fly plan lint test test-e2e test-autopilots test-all bench clean

# uv installs the same packages as pip from PyPI in seconds, not half a minute (most of pip's
# time goes to unpacking and byte-compiling numba, scipy and OpenCV); pip is the fallback.
$(BIN)/gcs-planner: pyproject.toml
	$(PY) -m venv $(VENV)
	($(BIN)/pip install -qq uv && $(BIN)/uv pip install -q --python $(BIN)/python -e '.[test,bench]') \
	  || $(BIN)/pip install -qq -e '.[test,bench]'
	env -u PYTHONDONTWRITEBYTECODE $(BIN)/python scripts/cache_bytecode.py
	touch $@

setup: $(BIN)/gcs-planner

fly: setup
	$(BIN)/gcs-planner fly --mission $(MISSION) --speedup 10 --report out/fly

plan: setup
	$(BIN)/gcs-planner plan --mission $(MISSION) --out out/plan.json --plot out/plan.png

# Static checks: ruff (pyproject's [tool.ruff.lint]) over all the Python here, mypy over the
# package (gcs_planner and sitl_stub; strict on gcs_planner/core/).
lint: setup
	$(BIN)/ruff check gcs_planner sitl_stub tests bench scripts
	$(BIN)/mypy

# The fast tier (virtual time, in-process); the e2e tier flies over real sockets and processes;
# the autopilots tier flies the real PX4 and ArduPilot SITL of ../shared/autopilots.
# The fast tier runs in TEST_WORKERS pytest-xdist processes (0: in this one), work-stealing.
TEST_WORKERS ?= 2
test: setup
	$(BIN)/python -m pytest -q -m "not e2e and not autopilots" -n $(TEST_WORKERS) --dist worksteal

test-e2e: setup
	$(BIN)/python -m pytest -q -m e2e

test-autopilots: setup
	$(BIN)/python -m pytest -q -m autopilots

test-all: test test-e2e test-autopilots

bench: setup
	for b in bench/*_bench.py; do $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) out .pytest_cache
