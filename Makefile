# Two entry points for a fresh machine: `make run` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

## Set up, then run the simulated cell end to end on the default mat.
run: $(STAMP)
	$(BIN)/rebar-cell run

## Set up, then run the linters, the type checker and the test suite.
test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/lint-imports
	$(BIN)/mypy cell drivers vision motion calibration mocks bench
	$(BIN)/pytest -q

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy cell drivers vision motion calibration mocks
	$(BIN)/lint-imports

bench: $(STAMP)
	$(BIN)/python -m bench.vision
	$(BIN)/python -m bench.ordering
	$(BIN)/python -m bench.cycle

clean:
	rm -rf $(VENV) runs
