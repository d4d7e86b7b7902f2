# All set-up happens here: `make run` and `make test` create .venv on first use.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test test-all lint bench clean-venv

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	# torch first, pinned: on these machines torch==2.13.0 resolves to a local CPU wheel
	# (pyproject.toml asks for torch>=2.4,<3; a bare range would pull a multi-GB CUDA build).
	$(BIN)/python -m pip install --quiet "torch==2.13.0"
	$(BIN)/python -m pip install --quiet -e ".[dev,sweep]"
	# compile the Numba kernels into their on-disk cache once, here, not in every process of
	# the first evaluation (src/rocketland/warmup.py)
	$(BIN)/python -m rocketland.warmup
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/rocketland evaluate --out results --force

test: $(STAMP)
	$(BIN)/python -m pytest -q

test-all: $(STAMP)
	$(BIN)/python -m pytest -q -m ""

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks

bench: $(STAMP)
	$(BIN)/python benchmarks/physics_throughput.py
	$(BIN)/python benchmarks/env_throughput.py
	$(BIN)/python benchmarks/update_throughput.py
	$(BIN)/python benchmarks/guidance_solve.py

clean-venv:
	rm -rf $(VENV)
