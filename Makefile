# Two commands for a fresh machine: `make demo` and `make test` (see README.md).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
OUT    ?= runs/demo

.PHONY: setup browser test lint demo demo-web bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP) browser

## The browser tests' headless browser (tests/service/test_browser*.py): Debian's chromium and chromium-driver,
## installed with apt-get when missing and running as root; otherwise a message, and those tests skip.
browser:
	@if command -v chromium >/dev/null 2>&1 && command -v chromedriver >/dev/null 2>&1; then :; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
		echo "installing chromium and chromium-driver (apt-get) for the browser tests"; \
		{ apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver >/dev/null; } \
			|| echo "NOTE: apt-get could not install chromium / chromium-driver: the browser tests will skip."; \
	else \
		echo "NOTE: chromium / chromium-driver are missing and this is not root: the browser tests will skip."; \
		echo "      Install them with: sudo apt-get install chromium chromium-driver"; \
	fi

## Lint, type-check and run the whole default test suite (three workers: most tests wait on a simulator's clock).
test: setup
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

## Start the bundled simulator and the web service (selfosc-mav serve) against it; print the page's URL.
demo-web: $(STAMP)
	$(BIN)/python scripts/demo_web.py --out runs/demo-web

bench: $(STAMP)
	$(BIN)/python benchmarks/paper_cases.py

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
