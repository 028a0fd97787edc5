# forage: the two set-up commands are `make reproduce` and `make test` (see README.md).
SHELL := /bin/bash
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
STORE ?= outputs/store
OUT ?= outputs
SEEDS ?= 20
PYTEST_ARGS ?=
# make test runs the test files in this many worker processes (pytest-xdist, a file's tests in one
# worker, so module fixtures are built once; in the order of the collection, which tests/conftest.py
# makes longest file first, instead of most tests first); 0 runs them in one process.
PYTEST_WORKERS ?= 2

.PHONY: help install test reproduce sweeps convergence figures check-outputs verify beyond baselines adaptation changing regime bench clean

help: ## list the targets
	@grep -hE '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-14s %s\n", $$1, $$2}'

$(STAMP): pyproject.toml Makefile
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test,launchers,duckdb]"
	@touch $(STAMP)

install: $(STAMP) ## create .venv and install forage with its test extra (idempotent)

test: install ## run the whole test suite ($(PYTEST_WORKERS) worker processes; PYTEST_WORKERS=0: one process)
	$(BIN)/python -m pytest -q -n $(PYTEST_WORKERS) --dist loadfile --no-loadscope-reorder $(PYTEST_ARGS)

sweeps: install ## Set I and Set II, $(SEEDS) seeds each, into $(STORE)
	$(BIN)/python -m forage +experiment=set1 -m 'seed=range($(SEEDS))' store.root=$(STORE)
	$(BIN)/python -m forage +experiment=set2 -m 'seed=range($(SEEDS))' store.root=$(STORE)

reproduce: sweeps convergence ## the main job: both experiment sets, 20 seeds each, all figures and the report
	$(BIN)/python -m pipelines --store $(STORE) --out $(OUT)

convergence: install ## the default cell of the regime study (5 x the paper's duration, $(SEEDS) seeds): verdicts at 1x, 2x, 5x
	$(BIN)/python -m pipelines.regime run --store $(STORE) --cells 0 --seeds $(SEEDS)
	$(BIN)/python -m pipelines.regime analyse --store $(STORE) --out $(OUT)

figures: install ## figures, summaries and report from $(STORE) (no simulation); fails on corrupt runs unless SKIP_CORRUPT=1
	$(BIN)/python -m pipelines --store $(STORE) --out $(OUT)$(if $(SKIP_CORRUPT), --skip-corrupt)

check-outputs: install ## fail if a figure, a summary key, the regime outputs or the report is missing in $(OUT)
	$(BIN)/python -m pipelines --out $(OUT) --check --regime

verify: install ## check the store: incomplete, missing, corrupt, orphaned runs
	$(BIN)/python -m forage.store verify $(STORE)

beyond: sweeps ## beyond the paper: sensitivity map (~2 min), drift overlay, GIF of Set II seed 0
	$(BIN)/python -m forage +experiment=sensitivity -m store.root=$(STORE)
	$(BIN)/python -m pipelines.sensitivity --store $(STORE) --out $(OUT)/figures
	$(BIN)/python -m pipelines.drift --store $(STORE) --experiment set2 --out $(OUT)/figures
	$(BIN)/python -m pipelines.animate --store $(STORE) --experiment set2 --seed 0 --out $(OUT)/animation/set2_seed0.gif

baselines: install ## learning rules vs baselines over N = 5..40, $(SEEDS) seeds: efficiency, verdicts, figure in $(OUT)/baselines
	$(BIN)/python -m pipelines.baselines run --store $(STORE) --seeds $(SEEDS)
	$(BIN)/python -m pipelines.baselines analyse --store $(STORE) --out $(OUT)/baselines

adaptation: sweeps ## when adaptation pays: VDR and response thresholds vs the best fixed P1 over N = 2..80, 4 supplies, 2 speeds, $(SEEDS) seeds (~21 min on 2 cores)
	$(BIN)/python -m pipelines.adaptation run --store $(STORE) --seeds $(SEEDS)
	$(BIN)/python -m pipelines.adaptation analyse --store $(STORE) --out $(OUT)
	$(BIN)/python -m pipelines --store $(STORE) --out $(OUT)

changing: sweeps ## when the environment changes or is unknown: generalist settings, 10 schedules vs the per-phase oracle, $(SEEDS) seeds, after make adaptation's store (tunings, ~10,700 scored runs of 900 s, ~2,700 of 2400 s: 39 min on 2 cores measured; docs/analysis.md)
	$(BIN)/python -m pipelines.adaptation run --store $(STORE) --seeds $(SEEDS)
	$(BIN)/python -m pipelines.adaptation analyse --store $(STORE) --out $(OUT)
	$(BIN)/python -m pipelines.changing run --store $(STORE) --out $(OUT) --seeds $(SEEDS)
	$(BIN)/python -m pipelines.changing analyse --store $(STORE) --out $(OUT) --seeds $(SEEDS)
	$(BIN)/python -m pipelines --store $(STORE) --out $(OUT)

CELLS ?= 64
regime: sweeps ## where the claims hold: $(CELLS) design cells + the defaults, $(SEEDS) seeds, 5 x the paper's duration (~9 min on 2 cores)
	$(BIN)/python -m pipelines.regime run --store $(STORE) --cells $(CELLS) --seeds $(SEEDS)
	$(BIN)/python -m pipelines.regime analyse --store $(STORE) --out $(OUT)
	$(BIN)/python -m pipelines --store $(STORE) --out $(OUT)

bench: install ## throughput benchmark (prints a table, writes outputs/bench/)
	$(BIN)/python bench/bench.py

clean: ## remove generated outputs (keeps .venv)
	rm -rf outputs/store outputs/figures outputs/analysis outputs/report outputs/bench outputs/hydra outputs/animation outputs/regime outputs/baselines outputs/adaptation outputs/changing
