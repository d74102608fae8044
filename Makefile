# Common tasks. `make test` is the test command CI runs (.ci/run).
# VENV can be overridden (make test VENV=/path/to/venv); scripts/setup.sh uses the same one.
VENV ?= .venv
PY := $(VENV)/bin/python
export VENV

.PHONY: setup test test-slow lint demo benchmark

setup:
	bash scripts/setup.sh

test: setup
	$(PY) -m pytest -q

test-slow: setup
	$(PY) -m pytest -q -m slow

lint:
	$(PY) -m ruff check .

demo: setup
	$(PY) scripts/demo.py

benchmark:
	$(PY) scripts/benchmark.py
