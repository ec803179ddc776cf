# Two commands: `make demo` and `make test`. Each creates .venv and installs the
# project into it first (PyPI only; no system packages are needed).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
DEMO_OUT ?= demo-out
# Test processes (pytest-xdist; one test file per process at a time, so a module's
# shared fixtures, such as its Ray instance, are made once). Most tests wait on
# subprocesses, servers and Ray, so two processes shorten the suite on 2 cores.
# TEST_WORKERS=0 runs it in one process.
TEST_WORKERS ?= 2

.PHONY: demo test lint install clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	@# An editable install of a mapped layout (services/ -> placeit) makes setuptools
	@# print a generic "Editable installation" notice; it says nothing about this project.
	PYTHONWARNINGS="ignore:Editable installation" $(BIN)/python -m pip install --quiet -e ".[all,dev]"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/placeit run mug-on-table --method cma_mae --budget 10000 --seed 0 --out $(DEMO_OUT)/mug-on-table --overwrite
	$(BIN)/python -m placeit.api.demo --out $(DEMO_OUT)/rest
	$(BIN)/python benchmarks/show_dataset.py $(DEMO_OUT)/mug-on-table

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile

clean:
	rm -rf $(VENV) $(DEMO_OUT) .pytest_cache .ruff_cache .mypy_cache
