# The two commands of the README's Quick start: `make run` and `make test`.
# Each creates .venv if needed and installs what it needs; a stamp file per
# extra set reinstalls only when pyproject.toml changes.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin

.PHONY: run test bench lint clean subscribe point browser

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

# The live page's test drives Debian's chromium through Playwright (never `playwright install`,
# which downloads a browser). Installed here when missing on Debian as root; elsewhere install a
# Chromium at /usr/bin/chromium (or set STABPLAT_CHROMIUM) yourself.
CHROMIUM ?= /usr/bin/chromium
browser:
	@if [ ! -x "$(CHROMIUM)" ] && [ -f /etc/debian_version ] && [ "$$(id -u)" = 0 ]; then \
		apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y chromium; fi

test: $(VENV)/.installed-test browser
	$(BIN)/python -m pytest $(ARGS)

# The examples in examples/, with the project's environment (ARGS as for the script):
# `make subscribe` prints every gateway's attitude; `make point ARGS="--pitch 10"` points it.
subscribe: $(VENV)/.installed-run
	$(BIN)/python examples/subscribe_attitude.py $(ARGS)

point: $(VENV)/.installed-run
	$(BIN)/python examples/point_platform.py $(ARGS)

bench: $(VENV)/.installed-test
	$(BIN)/stabplat bench all

lint: $(VENV)/.installed-test
	$(BIN)/ruff check gateway estimator evaluation protocol simulator tests benchmarks
	$(BIN)/mypy gateway estimator evaluation protocol simulator

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .hypothesis
