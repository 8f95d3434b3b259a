# skidbench: `make demo` runs the paper comparison, `make test` the whole suite,
# `make test-fast` its fast tier.
# All create .venv and install the project into it on a fresh machine.

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
OUT ?= runs/paper
# the exact versions CI and `make demo` install (pyproject.toml keeps compatible ranges);
# `make lock` refreshes it
LOCK := requirements/lock.txt

.PHONY: demo test test-fast lint bench clean can-utils lock

$(BIN)/python:
	$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 11), "skidbench needs Python >= 3.11"'
	$(PYTHON) -m venv $(VENV)

$(VENV)/.installed: pyproject.toml $(LOCK) | $(BIN)/python
	$(BIN)/python -m pip install -q -c $(LOCK) -e .
	touch $@

$(VENV)/.installed-dev: pyproject.toml $(LOCK) | $(BIN)/python
	$(BIN)/python -m pip install -q -c $(LOCK) -e '.[dev]'
	touch $@ $(VENV)/.installed

demo: $(VENV)/.installed
	$(BIN)/skidbench compare --out $(OUT)

# The whole suite (under 5 min on 2 cores), with the 15 longest tests listed at the end.
test: $(VENV)/.installed-dev can-utils
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q --durations=15

# The fast tier (under 60 s): no process started, no wall-clock wait, no full manoeuvre.
FAST := not slow and not subprocess and not wallclock
test-fast: $(VENV)/.installed-dev
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q -m "$(FAST)"

# can-utils (log2asc, canplayer) for the trace compatibility test, from Debian's packages
# when we may install them; without them that one test skips and says why.
can-utils:
	@command -v log2asc >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null \
	  && (apt-get update -qq && apt-get install -y -qq can-utils) >/dev/null 2>&1; } \
	  || echo "can-utils not installed: the log2asc trace test will be skipped"

# Re-resolve the lock from pyproject.toml's ranges (newest versions that fit, for the
# Python and platform CI uses) with uv's pip-compile; commit the result.
lock: | $(BIN)/python
	$(BIN)/python -m pip install -q 'uv>=0.5'
	{ printf '%s\n' \
	  "# The exact versions CI, make demo and make test install (pip install -c $(LOCK) ...)." \
	  "# Generated from pyproject.toml (with the dev extras) for Python 3.11 on Linux by" \
	  "#   uv pip compile pyproject.toml --extra dev --python-version 3.11 --python-platform linux" \
	  "# Refresh it with 'make lock' after changing a dependency, then run make test."; \
	  $(BIN)/uv pip compile -q --no-header pyproject.toml --extra dev --python-version 3.11 \
	    --python-platform linux; } > $(LOCK).tmp
	mv $(LOCK).tmp $(LOCK)

lint: $(VENV)/.installed-dev
	$(BIN)/ruff check .

bench: $(VENV)/.installed
	$(BIN)/python benchmarks/speed.py

clean:
	rm -rf $(VENV) runs .pytest_cache .ruff_cache
