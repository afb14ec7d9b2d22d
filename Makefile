# make run  : set up .venv and run the real process swarm (vform run obstacles)
# make test : set up .venv and run ruff + the test suite
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# the suite's tests mostly wait on real leases and clocks, with one core busy: two workers, each taking a whole test
# file at a time, so that a file's tests never overlap (tests in two files may: a test that finds processes by their
# command line looks for a run id only it uses)
TEST_WORKERS ?= 2

.PHONY: run test lint setup clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/vform run obstacles

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile

lint: $(STAMP)
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) runs .pytest_cache
