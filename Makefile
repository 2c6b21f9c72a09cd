# Two commands on a fresh machine: `make demo` and `make test`. Each bootstraps what it needs.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed-stamp
FMU     := build/ScaraPlant.fmu
export PYTHONDONTWRITEBYTECODE := 1

.PHONY: all demo test lint typecheck docs docs-check unit fmu venv bench stability clean prereqs chromium systemd-analyze

all: test

prereqs:
	@command -v $(PY) >/dev/null 2>&1 || { echo "error: $(PY) not found: install Python >= 3.11 (apt-get install python3 python3-venv)"; exit 1; }
	@$(PY) -c 'import sys; sys.exit(sys.version_info < (3, 11))' || { echo "error: $(PY) is older than 3.11: install Python >= 3.11"; exit 1; }
	@$(PY) -c 'import venv, ensurepip' >/dev/null 2>&1 || { echo "error: Python's venv module is missing: apt-get install python3-venv"; exit 1; }
	@command -v cc >/dev/null 2>&1 || command -v gcc >/dev/null 2>&1 || { echo "error: no C compiler: apt-get install gcc"; exit 1; }

$(STAMP): pyproject.toml | prereqs
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	@touch $@

venv: $(STAMP)

fmu: $(STAMP)
	$(BIN)/leadthrough fmu build

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: $(STAMP)
	$(BIN)/mypy contracts services plant_fmu leadthrough bench tests

# The generated blocks of README.md and docs/*.md (configuration reference, message graph, the
# checks' output, the demo's and the study's tables from docs/data/). After a new demo:
# `$(BIN)/python -m leadthrough.docs --from-demo out/demo`.
docs: $(STAMP)
	$(BIN)/python -m leadthrough.docs

# tests/test_docs.py (in `make test`) fails on a stale block as well.
docs-check: $(STAMP)
	$(BIN)/python -m leadthrough.docs --check

# The pendant's browser test drives Debian's chromium: installed here where we may (root, apt),
# else that one test is skipped with a one-line reason.
chromium:
	@command -v chromium >/dev/null 2>&1 || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    echo "installing Debian's chromium for the pendant's browser test"; \
	    apt-get install -y -q chromium chromium-driver >/dev/null 2>&1 || \
	    { apt-get update -q >/dev/null 2>&1 && apt-get install -y -q chromium chromium-driver >/dev/null 2>&1; } || \
	    echo "warning: could not install chromium: the pendant's browser test will be skipped"; \
	  else echo "note: no chromium (apt-get install chromium as root): the pendant's browser test will be skipped"; fi; }

# The systemd units' exposure test runs systemd-analyze --offline (systemd >= 250) on the
# generated units: installed here where we may, else that test is skipped with its reason.
systemd-analyze:
	@command -v systemd-analyze >/dev/null 2>&1 || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    echo "installing Debian's systemd for the units' exposure test"; \
	    apt-get install -y -q systemd >/dev/null 2>&1 || \
	    { apt-get update -q >/dev/null 2>&1 && apt-get install -y -q systemd >/dev/null 2>&1; } || \
	    echo "warning: could not install systemd: the units' exposure test will be skipped"; \
	  else echo "note: no systemd-analyze (apt-get install systemd as root): the exposure test will be skipped"; fi; }

unit: $(STAMP) fmu chromium systemd-analyze
	$(BIN)/python -m pytest -q

test: lint typecheck unit

demo: $(STAMP) fmu
	$(BIN)/leadthrough demo

stability: $(STAMP)
	$(BIN)/leadthrough check-stability --deploy deploy/single-host.yaml
	$(BIN)/leadthrough check-stability --deploy deploy/two-host.yaml

bench: $(STAMP) fmu
	$(BIN)/python -m bench.cores

clean:
	rm -rf build out .pytest_cache .mypy_cache .ruff_cache
