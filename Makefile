# Two set-up commands: `make demo` and `make test`. Both create .venv if missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# test processes (pytest-xdist): JAX compiles on one core, so two processes use a 2-core machine better
TEST_WORKERS ?= 2
# the project's packages installed by uv into .venv (from PyPI, about 15 s
# against a minute for pip from a fresh machine here)
INSTALL := $(BIN)/uv pip install -q --python $(BIN)/python

# the fast tier: closed-form laws, neighbour search, case validation and errors, analysis, calibration (no runs)
FAST_TESTS := tests/test_contact_laws.py tests/test_dmt.py tests/test_neighbors.py tests/test_analysis.py tests/test_calibration.py \
	tests/test_case_and_cli.py tests/test_data_safety.py tests/test_output_files.py \
	tests/test_pair_geometry.py tests/test_processes.py tests/test_fit.py tests/test_size_distributions.py \
	tests/test_bulk_procedures.py

.PHONY: demo test test-fast docs notebooks bench clean

$(STAMP): pyproject.toml
	test -d $(VENV) || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q uv
	$(INSTALL) -e ".[dev]" || $(BIN)/python -m pip install -q -e ".[dev]"  # pip where uv cannot reach its index
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/jaxdem demo --out demo_output
	$(BIN)/jaxdem-calibrate equivalent --gamma 0.0004 0.004

# PYTHONDONTWRITEBYTECODE emptied: the suite's ~30 Python processes (workers, CLI runs, notebook kernels) read the
# bytecode the first one wrote (uv installs none) instead of compiling jax, numpy, scipy and matplotlib each: ~3 s each
test: $(STAMP)
	PYTHONDONTWRITEBYTECODE= $(BIN)/python -m pytest -n $(TEST_WORKERS) --dist loadgroup --durations=15

test-fast: $(STAMP)
	PYTHONDONTWRITEBYTECODE= $(BIN)/python -m pytest -n $(TEST_WORKERS) -m "not slow" $(FAST_TESTS)

# the documentation site (mkdocs, API pages from the docstrings) into build/site; a warning fails it
docs: $(STAMP)
	$(BIN)/mkdocs build --strict

# JupyterLab (the `notebooks` extra) and the notebooks opened in it
notebooks: $(STAMP)
	$(INSTALL) -e ".[dev,notebooks]"
	$(BIN)/jupyter lab notebooks/

bench: $(STAMP)
	$(INSTALL) lammps mpich
	$(BIN)/python benchmarks/bench_spheres.py

clean:
	rm -rf $(VENV) demo_output .jax_cache
