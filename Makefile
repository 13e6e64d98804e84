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

test: $(BIN)/.installed
	$(BIN)/python -m pytest -q

# The inner loop: no browser, no database server, no slow test (markers in pyproject.toml).
# test_fuzz.py is all slow and builds its schemathesis cases while it is collected, so it is not collected.
test-fast: $(BIN)/.installed
	$(BIN)/python -m pytest -q -m "not browser and not db and not slow" --ignore=tests/app/api/test_fuzz.py

bench: $(BIN)/.installed
	$(BIN)/python bench/bench_planner.py --out bench/results/results.json

lint: $(BIN)/.installed
	$(BIN)/ruff check planner app tests bench scenarios
	$(BIN)/mypy --strict planner app
