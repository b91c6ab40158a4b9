# The two commands of the README's Quick start: `make run` and `make test`.
# Each creates .venv if needed and installs what it needs; a stamp file per
# extra set reinstalls only when pyproject.toml changes.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin

.PHONY: run test bench lint clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(VENV)/.installed-run: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e .
	touch $@

$(VENV)/.installed-test: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $@ $(VENV)/.installed-run

run: $(VENV)/.installed-run
	$(BIN)/stabplat run $(ARGS)

test: $(VENV)/.installed-test
	$(BIN)/python -m pytest $(ARGS)

bench: $(VENV)/.installed-test
	$(BIN)/stabplat bench all

lint: $(VENV)/.installed-test
	$(BIN)/ruff check gateway estimator evaluation protocol simulator tests benchmarks
	$(BIN)/mypy gateway estimator evaluation protocol simulator

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .hypothesis
