# Two commands on a fresh machine: `make run` and `make test` (see README.md).
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: install run plan test bench system-deps clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

# Debian packages and the local PostgreSQL / Redis the tests talk to
system-deps:
	bash scripts/system-deps.sh

# plan the bundled sample mesh with the CLI
plan: install
	$(VENV)/bin/spiral-inspect plan samples/tower_two_arms.stl -o out

run: plan

test: install system-deps
	$(PY) -m pytest -q

bench: install
	$(PY) -m bench.run_planner

clean:
	rm -rf out .pytest_cache
