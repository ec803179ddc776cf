# Two commands: `make demo` and `make test`. Each creates .venv and installs the
# project into it first (PyPI only; no system packages are needed).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
DEMO_OUT ?= demo-out

.PHONY: demo test lint install clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[all,dev]"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/placeit sample mug-on-table --n 2000 --seed 0 --out $(DEMO_OUT)/sample
	$(BIN)/python -c "import pyarrow.parquet as pq; t = pq.read_table('$(DEMO_OUT)/sample/placements.parquet'); print(t.num_rows, 'placements;', t.schema.names[:12], '...')"

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q

clean:
	rm -rf $(VENV) $(DEMO_OUT) .pytest_cache .ruff_cache .mypy_cache
