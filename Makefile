# Every target builds its own virtual environment on a fresh machine.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast lint venv clean

# requirements.lock pins every package to the versions the reports were made with. uv installs
# them (about 1.5 GB of wheels) in about 5 s where pip takes about 45 s on the 2-core machine, the
# same versions; pip does it where uv cannot be had (no PyPI: uv does not read pip's configuration).
UV := uv==0.13.15
$(STAMP): pyproject.toml requirements.lock
	$(PY) -m venv $(VENV)
	( $(BIN)/pip install -q $(UV) && $(BIN)/uv pip install -q --python $(BIN)/python -c requirements.lock \
	  -e '.[test,render]' ) || $(BIN)/pip install -q -c requirements.lock -e '.[test,render]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/cpgjax demo --out runs/demo

# The suite runs in one pytest worker process per core (pytest-xdist), a test file per worker at a
# time (module fixtures compile once), sharing one compilation cache (tests/conftest.py). Each
# process drops its compiled programs after every test file: their memory mappings would otherwise
# reach the kernel's vm.max_map_count (65,530) after ~370 compiled tests and abort XLA's compiler.
test: $(STAMP)
	$(BIN)/python -m pytest -q -n auto --dist loadfile

# The fast tier, to run while changing code: the pure JAX core (oscillator, mapper, IK, feedback,
# reward, NGnet, learner), sweep-file validation, file errors, the CLI's errors, reports and export
# from hand-written run directories and a checked-in one (tests/data/mini_run), the lint check; no
# MJX program and no native kernel is compiled (the kernel's first compile alone takes about 18 s).
# Tests marked `full` (fresh interpreters that import jax: checkpoint saves on a full disk, the
# wheel build) are left out here. `make test` runs all of these too.
FAST_TESTS := $(addprefix tests/test_,$(addsuffix .py,oscillator mapper kinematics feedback reward \
	ngnet learner sweep file_errors cli progress report_provenance run_fixture paths lint layers api))
test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -n auto -m "not full" $(FAST_TESTS)

# pyproject.toml's [tool.ruff] rules and format; tests/test_lint.py holds the suite to them.
lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

clean:
	rm -rf $(VENV) runs .pytest_cache .jax_cache
