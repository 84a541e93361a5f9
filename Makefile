# Two entry points for a fresh machine (see README): `make figures` and `make test`.
# Each builds .venv from environment-lock.txt when it is missing or older than the lock.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-from-lock
PROFILE ?= lite

.PHONY: venv figures report test test-slow lint lock bench clean-build

$(STAMP): environment-lock.txt pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	# The lock pins every package (--no-deps: nothing to resolve). pip compiles the installed
	# files on one core; compileall does it on every core instead (the bytecode must exist:
	# with PYTHONDONTWRITEBYTECODE set, every process would otherwise compile torch again).
	$(BIN)/pip install --quiet --no-deps --no-compile -r environment-lock.txt
	# (Its exit status is ignored, as pip ignores it: torch ships a Python 3.12-only test file.)
	$(BIN)/python -m compileall -q -j 0 $(VENV)/lib > /dev/null || true
	$(BIN)/pip install --quiet --no-deps --no-build-isolation -e .
	touch $@

venv: $(STAMP)

figures: $(STAMP)
	$(BIN)/paper-repro figures --profile $(PROFILE)

# The executed notebooks of the last `make figures` as a static site: build/report/index.html.
report: $(STAMP)
	$(BIN)/paper-repro report

test: $(STAMP)
	$(BIN)/python -m pytest

test-slow: $(STAMP)
	$(BIN)/python -m pytest -m slow

lint: $(STAMP)
	$(BIN)/ruff check paper_repro tests benchmarks notebooks
	$(BIN)/ruff format --check paper_repro tests benchmarks

bench: $(STAMP)
	$(BIN)/paper-repro bench

# Regenerate the lock after editing pyproject.toml's dependencies.
lock:
	$(BIN)/pip-compile --extra dev --strip-extras --allow-unsafe --no-emit-index-url \
	    --no-emit-find-links -o environment-lock.txt pyproject.toml

clean-build:
	rm -rf build/notebooks build/report build/quick-figures build/scratch-figures
