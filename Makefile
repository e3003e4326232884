# Entry points: `make demo` and `make test` (see README.md). Both create .venv if it is
# missing and (re)install the package when pyproject.toml or constraints.txt changed;
# running them again does no extra work. They install the exact versions of
# constraints.txt (what CI tests); `make test-latest` runs the suite on the newest versions
# that pyproject.toml allows, in .venv-latest, and `make lock` records those as the new
# constraints.txt.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP_BASE := $(VENV)/.installed-base
STAMP_TEST := $(VENV)/.installed-test
STAMP_BENCH := $(VENV)/.installed-bench
DEMO_OUT ?= runs/demo
LOCK := constraints.txt
LATEST := .venv-latest

.PHONY: demo test test-latest lock bench studies lint install clean

$(BIN)/python:
	@$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 11), sys.version' 2>/dev/null || \
		{ echo "rcrid needs Python >= 3.11 as $(PYTHON) (make PYTHON=python3.11 ...)"; exit 1; }
	$(PYTHON) -m venv $(VENV) || { rm -rf $(VENV); \
		echo "'$(PYTHON) -m venv' failed; on Debian/Ubuntu install the venv module:" \
		"apt-get install python3-venv"; exit 1; }

$(STAMP_BASE): $(BIN)/python pyproject.toml $(LOCK)
	$(BIN)/python -m pip install --quiet -c $(LOCK) -e .
	touch $@

$(STAMP_TEST): $(BIN)/python pyproject.toml $(LOCK)
	$(BIN)/python -m pip install --quiet -c $(LOCK) -e ".[test,dask]"
	touch $@ $(STAMP_BASE)

install: $(STAMP_BASE)

demo: $(STAMP_BASE)
	$(BIN)/rcrid demo --out $(DEMO_OUT) --force

# ruff and pytest both run, so that one report shows every problem; either failing fails.
# pytest runs on one worker per core, each test file (or xdist group) on one worker, the
# expensive ones first (tests/conftest.py); `make test PYTEST_JOBS=0` runs it serially.
PYTEST_JOBS ?= auto
PYTEST_PARALLEL := -n $(PYTEST_JOBS) --dist loadgroup --no-loadscope-reorder
test: $(STAMP_TEST)
	@lint=0; $(BIN)/ruff check . || lint=1; \
	$(BIN)/python -m pytest -q $(PYTEST_PARALLEL); tests=$$?; \
	if [ $$lint -ne 0 ]; then echo "make test: ruff found problems (see above)"; fi; \
	if [ $$tests -ne 0 ]; then exit $$tests; fi; exit $$lint

# Not part of CI: the newest releases inside the ranges of pyproject.toml, in a venv of its
# own; prints the versions that differ from constraints.txt, then runs ruff and the suite
# (its exit status is theirs).
test-latest:
	rm -rf $(LATEST)
	$(PYTHON) -m venv $(LATEST)
	$(LATEST)/bin/python -m pip install --quiet --upgrade -e ".[test,dask]"
	@echo "make test-latest: versions that differ from $(LOCK):"
	@$(LATEST)/bin/python .ci/lockdiff.py $(LOCK)
	@lint=0; $(LATEST)/bin/ruff check . || lint=1; \
	$(LATEST)/bin/python -m pytest -q $(PYTEST_PARALLEL); tests=$$?; \
	if [ $$tests -ne 0 ]; then echo "make test-latest: the suite fails on the newest" \
		"versions (CI tests those of $(LOCK))"; exit $$tests; fi; exit $$lint

# constraints.txt anew from the newest releases (after `make test-latest` passed)
lock:
	@test -x $(LATEST)/bin/python || { echo "run 'make test-latest' first"; exit 1; }
	$(LATEST)/bin/python .ci/lockdiff.py $(LOCK) --freeze $(LOCK)

$(STAMP_BENCH): $(STAMP_TEST)
	$(BIN)/python -m pip install --quiet -c $(LOCK) -e ".[test,dask,bench]"
	touch $@

bench: $(STAMP_BENCH)
	$(BIN)/python -m benchmarks

# every shipped study at full size, one table of key figures against docs/results.md
STUDIES_OUT ?= runs/studies
studies: $(STAMP_BASE)
	$(BIN)/python -m benchmarks.studies --out $(STUDIES_OUT)

lint: $(STAMP_TEST)
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) $(LATEST) fmus/build .pytest_cache .ruff_cache build dist *.egg-info
