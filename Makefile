# Two commands (README): `make demo` and `make test`. Both create the venv and install from pyproject.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: all venv demo test lint bench clean

all: test

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/invehicle demo

lint: $(STAMP)
	$(VENV)/bin/ruff check invehicle tests tools

# The safety-critical modules' tests run once, in the second run, under the coverage gate.
COVERED := tests/control tests/runtime/test_sync.py

test: $(STAMP) lint
	$(PY) -m pytest --ignore=tests/control --ignore=tests/runtime/test_sync.py
	$(PY) -m pytest -q -p no:cacheprovider $(COVERED) --cov --cov-config=tests/control/coverage.ini

bench: $(STAMP)
	$(PY) tools/bench/bus.py
	$(PY) tools/bench/sim.py
	$(PY) tools/bench/model.py
	$(PY) tools/bench/runtime.py

clean:
	rm -rf $(VENV) build *.egg-info
