# Two set-up commands: `make demo` and `make test`. Both create .venv if missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# test processes (pytest-xdist): JAX compiles on one core, so two processes use a 2-core machine better
TEST_WORKERS ?= 2

.PHONY: demo test bench clean

$(STAMP): pyproject.toml
	test -d $(VENV) || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[dev]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/jaxdem demo --out demo_output
	$(BIN)/jaxdem-calibrate equivalent --gamma 0.0004 0.004

test: $(STAMP)
	$(BIN)/python -m pytest -n $(TEST_WORKERS) --dist loadgroup

bench: $(STAMP)
	$(BIN)/python -m pip install -q lammps mpich
	$(BIN)/python benchmarks/bench_spheres.py

clean:
	rm -rf $(VENV) demo_output
