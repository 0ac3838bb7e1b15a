# throwcli: `make demo` and `make test` each set up the environment from scratch when needed.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
PY     := $(BIN)/python
STAMP  := $(VENV)/.installed
SAMPLE ?= flights/sample_plain
DB     ?= reference_db/reference_db.csv
PYTEST_ARGS ?=

.PHONY: venv demo test test-fast smoke bench clean clean-cache

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/throwcli detect $(SAMPLE) --out results/demo --plots
	$(BIN)/throwcli predict results/demo/tracks.csv --db $(DB) --out results/demo --plots

test: $(STAMP)
	$(PY) -m pytest -q $(PYTEST_ARGS)
	$(MAKE) smoke

test-fast: $(STAMP)
	$(PY) -m pytest -q -m "not slow" $(PYTEST_ARGS)

# CI's smoke check: every command on every bundled flight.
smoke: $(STAMP)
	$(PY) scripts/smoke.py

bench: $(STAMP)
	$(BIN)/throwcli bench $(SAMPLE) --out results/bench

# Numba checks a cached kernel against its own file only: clear after editing helpers
clean-cache:
	find throwcli -name '*.nbi' -delete -o -name '*.nbc' -delete

clean: clean-cache
	rm -rf $(VENV) results .pytest_cache
