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

.PHONY: run test lint bench install clean browser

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
	$(BIN)/lint-imports --no-cache

# the browser tests (tests/test_console.py) drive Debian's Chromium through Playwright, no browser
# download: installed here when run as root (as .ci/run is), else one line says what to install
CHROMIUM := $(or $(BFD_TEST_CHROMIUM),/usr/bin/chromium)
browser:
	@test -x $(CHROMIUM) || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    echo "installing Debian's chromium for the browser tests"; \
	    export DEBIAN_FRONTEND=noninteractive; \
	    apt-get install -y -q chromium >/dev/null 2>&1 || \
	      { apt-get update -q >/dev/null && apt-get install -y -q chromium >/dev/null; } || \
	      { echo "make test: apt-get could not install chromium, which the browser tests need"; exit 1; }; \
	  else \
	    echo "make test: the browser tests need Chromium at $(CHROMIUM): sudo apt-get install chromium"; \
	    exit 1; \
	  fi; }

# four test processes on two cores (pytest-xdist): much of a test's time is spent waiting for a
# server, a worker or a database, and a test that waits leaves its core to another; worksteal
# moves queued tests to a process that ran out of them, so the slowest module is not one long tail.
# Each process has its own SQLite files, PostgreSQL databases and port range (tests/support)
# The query's compiled loops (numba, cached beside the code) are compiled once, beside the lint,
# before the test processes start: in a fresh clone every test process and server compiled them
# at once (47 s of CPU each) until one had written the cache
TEST_PROCESSES ?= 4
WARM := $(BIN)/python -c "from app.physics.dae import warm_up; warm_up()"
test: install browser
	@$(WARM) & warm=$$!; $(MAKE) --no-print-directory lint; lint=$$?; wait $$warm && [ $$lint = 0 ]
	$(BIN)/pytest -q -n $(TEST_PROCESSES) --dist worksteal --durations=20

bench: install
	$(BIN)/python benchmarks/physics_core.py

clean:
	rm -rf $(VENV) $(TOOLS)
