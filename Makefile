# serlfd: the two commands that matter are `make test` and `make reproduce-paper`.
PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
PROFILE ?= quick
RESULTS ?= results
FUZZ_EXAMPLES ?= 250
export PYTHONHASHSEED := 0

.PHONY: venv test lint fuzz bench reproduce-paper reports demos clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# torch first, pinned. From PyPI alone (an ordinary machine) this is the CUDA build; for the CPU-only wheel, before make: python3.11 -m venv .venv && .venv/bin/pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[test,ray,minari]'
	touch $(STAMP)

venv: $(STAMP)

test: $(STAMP)
	# one pytest worker per core (pytest-xdist): the suite takes about half the time on 2 cores
	$(BIN)/python -m pytest -q -n auto

lint: $(STAMP)
	$(BIN)/ruff check serlfd_cli tests scripts
	$(BIN)/ruff format --check serlfd_cli tests scripts

fuzz: $(STAMP)
	# Every property test (recipes, demo files, command lines, tracking URIs) with FUZZ_EXAMPLES
	# examples each, 1,000 in all by default (`make test` runs a few dozen each); the last line
	# gives the count and the outcome.
	SERLFD_FUZZ_EXAMPLES=$(FUZZ_EXAMPLES) $(BIN)/python -m pytest -q -m fuzz -p no:cacheprovider tests/test_faults.py

bench: $(STAMP)
	# Stable-Baselines3 is the baseline of the throughput comparison: a benchmark-only extra.
	$(BIN)/pip install -q -e '.[bench]'
	$(BIN)/python scripts/bench.py $(BENCH_ARGS)

demos: $(STAMP)
	$(BIN)/python scripts/record_demos.py

reproduce-paper: $(STAMP)
	$(BIN)/python scripts/reproduce_paper.py --profile $(PROFILE) --results $(RESULTS)

reports: $(STAMP)
	# every study's page, results/claims.csv and results/README.md from the committed ledgers
	$(BIN)/python scripts/reproduce_paper.py --report-only --results $(RESULTS)

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
