# The two set-up commands of the README: `make run` and `make test` (each creates .venv on first use).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: run test test-fast bench lint

$(BIN)/.installed: pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,commonroad]'
	touch $@

run: $(BIN)/.installed
	$(BIN)/csplan serve

# Two workers, a test file each at a time (module fixtures stay whole); then, in one process, the
# tests marked `alone`: those that measure how threads share the CPU, and the schemathesis fuzz,
# whose cases share one test name, which xdist cannot tell apart.
test: $(BIN)/.installed
	$(BIN)/python -m pytest -q -n 2 --dist loadfile -m "not alone" --ignore=tests/app/api/test_fuzz.py
	$(BIN)/python -m pytest -q -p no:xdist -m alone

# The inner loop: no browser, no database server, no slow test (markers in pyproject.toml).
# test_fuzz.py is all slow and builds its schemathesis cases while it is collected, so it is not collected.
test-fast: $(BIN)/.installed
	$(BIN)/python -m pytest -q -n 2 --dist loadfile -m "not browser and not db and not slow and not alone" --ignore=tests/app/api/test_fuzz.py

bench: $(BIN)/.installed
	$(BIN)/python bench/bench_planner.py --out bench/results/results.json

lint: $(BIN)/.installed
	$(BIN)/ruff check planner app tests bench scenarios
	$(BIN)/mypy --strict planner app
