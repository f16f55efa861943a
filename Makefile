# The README's commands. A new user needs only `make demo` and `make test`; `make test-fast`
# runs the unit and protocol tests in a few minutes.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: setup test test-fast demo lint bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	# The CPU build of torch lies on this machine's disk; a plain `torch` may pull a CUDA build.
	$(BIN)/pip install torch==2.13.0
	$(BIN)/pip install -e '.[all]'
	touch $(STAMP)

# The runtime's packages are also type-checked against Python 3.10's standard library, the
# oldest the runtime installs on (JetPack 6, ROS 2 Humble).
MYPY := $(BIN)/mypy protocols runtime ground_station sim_vehicle trainer benchmarks
MYPY_RUNTIME := $(BIN)/mypy --python-version 3.10 protocols runtime ground_station

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(MYPY)
	$(MYPY_RUNTIME)
	$(BIN)/pytest -q

test-fast: $(STAMP)
	$(BIN)/pytest -q -m "not slow"

demo: $(STAMP)
	$(BIN)/ppmc-demo --out runs/demo

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(MYPY)
	$(MYPY_RUNTIME)

bench: $(STAMP)
	$(BIN)/python benchmarks/env_throughput.py

clean:
	rm -rf $(VENV) runs .pytest_cache .mypy_cache .ruff_cache
