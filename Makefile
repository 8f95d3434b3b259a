# skidbench: `make demo` runs the paper comparison, `make test` the whole suite.
# Both create .venv and install the project into it on a fresh machine.

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
OUT ?= runs/paper

.PHONY: demo test lint bench clean can-utils

$(BIN)/python:
	$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 11), "skidbench needs Python >= 3.11"'
	$(PYTHON) -m venv $(VENV)

$(VENV)/.installed: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e .
	touch $@

$(VENV)/.installed-dev: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e '.[dev]'
	touch $@ $(VENV)/.installed

demo: $(VENV)/.installed
	$(BIN)/skidbench compare --out $(OUT)

test: $(VENV)/.installed-dev can-utils
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q

# can-utils (log2asc, canplayer) for the trace compatibility test, from Debian's packages
# when we may install them; without them that one test skips and says why.
can-utils:
	@command -v log2asc >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null \
	  && (apt-get update -qq && apt-get install -y -qq can-utils) >/dev/null 2>&1; } \
	  || echo "can-utils not installed: the log2asc trace test will be skipped"

lint: $(VENV)/.installed-dev
	$(BIN)/ruff check .

bench: $(VENV)/.installed
	$(BIN)/python benchmarks/speed.py

clean:
	rm -rf $(VENV) runs .pytest_cache .ruff_cache
