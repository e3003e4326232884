# Entry points: `make demo` and `make test` (see README.md). Both create .venv if it is
# missing and (re)install the package when pyproject.toml changed; running them again
# does no extra work.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP_BASE := $(VENV)/.installed-base
STAMP_TEST := $(VENV)/.installed-test
STAMP_BENCH := $(VENV)/.installed-bench
DEMO_OUT ?= runs/demo

.PHONY: demo test bench studies lint install clean

$(BIN)/python:
	@$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 11), sys.version' 2>/dev/null || \
		{ echo "rcrid needs Python >= 3.11 as $(PYTHON) (make PYTHON=python3.11 ...)"; exit 1; }
	$(PYTHON) -m venv $(VENV) || { rm -rf $(VENV); \
		echo "'$(PYTHON) -m venv' failed; on Debian/Ubuntu install the venv module:" \
		"apt-get install python3-venv"; exit 1; }

$(STAMP_BASE): $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet -e .
	touch $@

$(STAMP_TEST): $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet -e ".[test,dask]"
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

$(STAMP_BENCH): $(STAMP_TEST)
	$(BIN)/python -m pip install --quiet -e ".[test,dask,bench]"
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
	rm -rf $(VENV) fmus/build .pytest_cache .ruff_cache build dist *.egg-info
