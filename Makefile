# The two commands of the README: `make demo` and `make test`. Both set up .venv first (idempotent).
VENV := .venv
BIN := $(VENV)/bin
export RERUN_ANALYTICS := 0

.PHONY: setup demo test test-fast bench lint
setup:
	@bash scripts/setup.sh

demo: setup
	$(BIN)/artistream demo --out out/demo

# The full suite, slow integration tests included (what CI runs).
test: setup
	$(BIN)/python -m pytest -q

test-fast: setup
	$(BIN)/python -m pytest -q -m "not slow"

bench: setup
	$(BIN)/artistream bench --out out/bench.json

lint: setup
	$(BIN)/ruff check streamer estimator tests
