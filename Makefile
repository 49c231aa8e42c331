# Two commands: `make demo` and `make test`. Each sets up .venv on first use.
# `make check`: ruff and the fast tier of the tests (the slow ones: tests/conftest.py's SLOW).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin

.PHONY: demo test check lint bench mutants clean

$(BIN)/python:
	@$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 11), "Python 3.11+ needed"' \
	  || { echo "tvude needs Python 3.11 or newer as $(PYTHON)"; exit 1; }
	@$(PYTHON) -m venv $(VENV) || { echo "python3 -m venv failed: on Debian, apt-get install python3-venv"; rm -rf $(VENV); exit 1; }
	$(BIN)/python -m pip install -q --upgrade pip

$(VENV)/.demo: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e .
	@touch $@

$(VENV)/.test: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e ".[test]"
	@touch $@ $(VENV)/.demo

demo: $(VENV)/.demo
	$(BIN)/tvude model info
	$(BIN)/tvude experiment all --out out/experiments

# two pytest-xdist workers, a test file each at a time (its module fixtures built once);
# firmware images and the plant FMU are built once for both (tests/run_once.py)
TEST_WORKERS ?= 2
test: $(VENV)/.test
	$(BIN)/python -m pytest -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder

# the fast tier: every test not marked slow (tests/conftest.py), and ruff
check: $(VENV)/.test
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder -m "not slow"

lint: $(VENV)/.test
	$(BIN)/ruff check .

mutants: $(VENV)/.test
	@mkdir -p out
	$(BIN)/python tools/mutants.py --json out/mutants.json

bench: $(VENV)/.test
	$(BIN)/python tools/bench_ops.py

clean:
	rm -rf build out .pytest_cache .hypothesis
