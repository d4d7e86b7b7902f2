# All set-up happens here: `make run` and `make test` create .venv on first use.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test test-all lint bench clean-venv

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	# torch first, in a range that resolves to the CPU wheel here (2.13.0+cpu): the newest
	# torch these registries hold, 2.14.1, is the CUDA build with ~2 GB of nvidia wheels, which
	# pyproject.toml's torch>=2.4,<3 alone would pick.
	$(BIN)/python -m pip install --quiet "torch>=2.4,<2.14"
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
