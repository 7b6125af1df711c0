# vcmrig — two commands: `make run` (whole stack on loopback) and `make test`.
PY      ?= python3
VENV    ?= .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
PYTEST_ARGS ?=

.PHONY: run test test-all test-fast pytest-fast lint lint-js typecheck pytest bench simulate paper clean install browser web

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

$(STAMP): $(BIN)/python pyproject.toml | web
	$(BIN)/python -m pip install -q -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

# Dashboard (web/): npm installs uPlot from the lock file, `npm run build` writes web/dist/ (served at /).
WEB_SRC := $(shell find web/src -type f 2>/dev/null)

web/node_modules/.package-lock.json: web/package.json web/package-lock.json
	cd web && npm ci --no-audit --no-fund --loglevel=error

web/dist/build.json: web/node_modules/.package-lock.json web/build.mjs $(WEB_SRC)
	cd web && npm run --silent build

web: web/dist/build.json

# Browser tests drive Debian's chromium; CI starts clean, so install it when missing.
browser:
	command -v chromium >/dev/null || (apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y chromium)

run: $(STAMP)
	$(BIN)/vcmrig up

lint: $(STAMP)
	$(BIN)/ruff check services tests bench
	$(BIN)/ruff format --check services tests bench

typecheck: $(STAMP)
	$(BIN)/mypy

# The dashboard's JS (web/eslint.config.js). npx fetches the pinned eslint into npm's cache on its
# first run, so this is not part of `make test`: CI would then depend on the registry for a tool.
ESLINT ?= eslint@9.39.5
lint-js:
	cd web && npx --yes $(ESLINT) --max-warnings 0 .

# `make test` (CI) runs everything: unit, CLI and in-process suites, the multi-process Zenoh stacks
# (marker `integration`) and the real-browser dashboard suite (marker `browser`).
# `make test-fast` skips the two marked groups (about a minute) for the edit-compile loop.
pytest: $(STAMP) browser
	$(BIN)/pytest $(PYTEST_ARGS)

pytest-fast: $(STAMP)
	$(BIN)/pytest -m "not integration and not browser" $(PYTEST_ARGS)

test: lint typecheck pytest

test-fast: lint typecheck pytest-fast

# kept as an alias of `make test`
test-all: test

bench: $(STAMP)
	$(BIN)/python bench/run_all.py

simulate: $(STAMP)
	$(BIN)/vcmrig simulate --out out/simulate

paper: $(STAMP)
	$(BIN)/vcmrig paper --out out/paper

clean:
	rm -rf $(VENV) out .pytest_cache .mypy_cache .ruff_cache web/dist web/node_modules
