# The README's two commands: `make run` and `make test`. Everything else is a step they need.
PYTHON ?= python3
UV_VERSION := 0.13.8
TOOLS := .tools
UV := $(TOOLS)/bin/uv
VENV := .venv
BIN := $(VENV)/bin
# Many small matrix products on 2 cores: BLAS threads only thrash (see style.md).
export OMP_NUM_THREADS := 1
export OPENBLAS_NUM_THREADS := 1
export MKL_NUM_THREADS := 1

.PHONY: run test lint bench install clean

$(UV):
	$(PYTHON) -m venv $(TOOLS)
	$(TOOLS)/bin/pip install --quiet uv==$(UV_VERSION)

$(BIN)/bfd: $(UV) pyproject.toml uv.lock
	$(UV) sync --frozen --quiet
	@touch $@

install: $(BIN)/bfd

# migrate the SQLite database, seed the paper's bridge and truck, queue their precompute, start a
# worker and the API; prints the admin key and a curl for optimal damping
run: install
	$(BIN)/bfd up

lint: install
	$(BIN)/ruff check app workers tests benchmarks migrations examples
	$(BIN)/ruff format --check app workers tests benchmarks migrations examples
	$(BIN)/mypy

test: lint
	$(BIN)/pytest -q

bench: install
	$(BIN)/python benchmarks/physics_core.py

clean:
	rm -rf $(VENV) $(TOOLS)
