# Two commands for a newcomer: `make run` and `make test`. Both set up .venv first.
PYTHON ?= python3
VENV   ?= .venv
# torch as pip resolves it: the CPU build where pip is pointed at a CPU wheelhouse; from the public PyPI
# index on Linux x86-64 that is the CUDA build. CPU-only from PyPI:
#   make setup TORCH_SPEC="torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu"
TORCH_SPEC ?= torch==2.13.0
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: setup run test test-fast lint bench clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet $(TORCH_SPEC)
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

run: $(STAMP)
	$(PY) launch/swarm.py --n 16 --rtf auto

lint: $(STAMP)
	$(PY) -m ruff check .

test: $(STAMP) lint
	$(PY) -m pytest

test-fast: $(STAMP) lint
	$(PY) -m pytest -m 'not slow'

bench: $(STAMP)
	$(PY) launch/bench.py --json

clean:
	rm -rf $(VENV) build *.egg-info
