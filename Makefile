# aligntune: `make demo` runs the main job, `make test` the test suite.
# Each bootstraps .venv (Python >= 3.10, pinned torch CPU build) when missing.

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
#: Every extra the demo and the tests use (the base install alone is the controller's).
EXTRAS := tune,hardware,cluster,dashboard,dev

.PHONY: demo test lint test-parallel test-fast mutation bench clean-venv

$(STAMP): pyproject.toml requirements.lock
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c requirements.lock -e '.[$(EXTRAS)]'
	touch $(STAMP)

DEMO_STUDY := fix_grad-HS-H
DEMO_CONFIG := runs/exports/$(DEMO_STUDY).yaml

demo: $(STAMP)
	$(BIN)/aligntune scenarios
	$(BIN)/aligntune regimes
	$(BIN)/aligntune benchmark --out runs/benchmarks/demo --save-paths
	$(BIN)/aligntune tune --algorithm fix_grad --regime HS-H --trials 30
	$(BIN)/aligntune export --study-name $(DEMO_STUDY) --out $(DEMO_CONFIG) --force
	$(BIN)/aligntune align --config $(DEMO_CONFIG) --scenario scan_07_x060_y060 \
		--plot runs/exports/$(DEMO_STUDY)-align.png

#: The whole suite, slow tests included, in one process. Two xdist workers did not pay
#: on the shared 2-core machine (docs/mutation.md, "Suite time"): `make test-parallel`
#: has them (PostgreSQL tests stay in one group) for a machine with idle cores.
test: $(STAMP)
	$(BIN)/python -m pytest -q

#: ruff over the whole tree (config in pyproject.toml); CI runs it before the tests.
lint: $(STAMP)
	$(BIN)/ruff check .

test-parallel: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 --dist loadgroup

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow"

#: Mutation testing (slow, not part of `make test`): mutmut per module with its own
#: fast tests; summary in mutants-work/summary.json, report in docs/mutation.md.
mutation: $(STAMP)
	PYTHONPATH=$(CURDIR) $(BIN)/python tests/mutation/run_mutation.py --jobs 2

bench: $(STAMP)
	$(BIN)/python bench/bench_stage.py

clean-venv:
	rm -rf $(VENV)
