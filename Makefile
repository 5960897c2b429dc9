# Two commands for a fresh machine: `make demo` and `make test` (see README.md).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
OUT    ?= runs/demo

.PHONY: setup test lint demo bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

## Lint, type-check and run the whole default test suite (three workers: most tests wait on a simulator's clock).
test: $(STAMP)
	$(BIN)/ruff check selfosc_mav sim tests benchmarks
	$(BIN)/mypy
	$(BIN)/python -m pytest -n 3

lint: $(STAMP)
	$(BIN)/ruff check selfosc_mav sim tests benchmarks
	$(BIN)/ruff format --check selfosc_mav sim tests benchmarks
	$(BIN)/mypy

## Start the bundled simulator, tune yaw and depth against it, show where the report and plot are.
demo: $(STAMP)
	$(BIN)/python scripts/demo.py --out $(OUT)

bench: $(STAMP)
	$(BIN)/python benchmarks/paper_cases.py

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
