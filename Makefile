# Every target builds its own virtual environment on a fresh machine.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test venv clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test,render]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/cpgjax demo --out runs/demo

# tests/test_workers.py runs in its own process: in one process after the rest of the suite, XLA's
# CPU compiler aborted the interpreter while compiling its chunk (2026-12-12, jax 0.10.2; cause not
# found), while the file alone passes.
test: $(STAMP)
	$(BIN)/python -m pytest -q --ignore=tests/test_workers.py
	$(BIN)/python -m pytest -q tests/test_workers.py

clean:
	rm -rf $(VENV) runs .pytest_cache .jax_cache
